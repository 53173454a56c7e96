"""Statistics that count training runs: the study's endpoints with crossed bootstrap intervals, the variance
decomposition that sizes a design, and the gated verdict.

A method's success on a scene varies far more between training runs (~7-25 pp) than between test episodes of
one run (~2 pp), so an interval over episodes of one network says that two networks differ, not two methods.
Every run flies the same layouts (starts, goals and obstacle positions, shared by every scenario), so layouts
are crossed with runs: a hard layout is hard for every run; and every pretrain seed is finetuned with the same
finetune seeds (the same training scenes), so finetune seeds are crossed with pretrain seeds. The interval
resamples, per replicate, each arm's pretrain-seed, finetune-seed and run effects (paired arms first combined
run by run) and one shared set of layout effects for every run and arm, each reflated to its method-of-moments
variance (``crossed_samples``, ``decompose``). Drawing layouts afresh within each run (the nested scheme, kept
for contrast) averages a layout's difficulty away over runs and understates the interval.

Per run and layout, SR(scenario) = share of the layout's UAVs that arrived. The endpoints:
- main effect = SR_CRL(unseen) - SR_RAE(unseen): the paper's claim (table 5), the primary endpoint;
- DiD = [SR_CRL(unseen) - SR_CRL(cube)] - [SR_RAE(unseen) - SR_RAE(cube)]: whether the gain is specific to
  unseen shapes (the paper's explanation), the secondary endpoint;
- per arm: the shape gap SR(unseen) - SR(cube); f_obs = SR(no obstacles) - SR(cube), how much of the outcome
  obstacles decide at all, which bounds any shape effect; SR(sphere) - SR(cube), a seen-shape control that
  should be near 0; the flip rate, the share of (layout, UAV) trials whose success differs between cube and
  unseen.

Everything here is a pure function of trial records (``crl evaluate``'s ``trials.csv``).

The package: ``runs`` (trial records as runs and arms), ``variance`` (components, half-widths, detectable
effects), ``bootstrap`` (the intervals), ``designs`` (what a pilot says to run), ``rules`` (the decision rule and
the gates), ``analysis`` (``study`` itself) and ``aggregate`` (rliable's IQM, probability of improvement and
performance profiles over runs). Every name is re-exported here, where callers import it.
"""

from crl.evaluate.between_runs.aggregate import (  # noqa: F401
                                                 TASKS,
                                                 arm_scores,
                                                 iqm,
                                                 probability_of_improvement,
                                                 rliable_summary,
                                                 score_distribution,
                                                 stratified_bootstrap,
)
from crl.evaluate.between_runs.analysis import (  # noqa: F401
                                                 ARM_ENDPOINTS,
                                                 ORACLE,
                                                 POSITIVE_CONTROL,
                                                 RANDOM_ARM,
                                                 SCRIPTED,
                                                 SEEKER,
                                                 anchor_labels,
                                                 anchors,
                                                 arm_statistics,
                                                 paired_view,
                                                 study,
)
from crl.evaluate.between_runs.bootstrap import (  # noqa: F401
                                                 LARGE_DRAW,
                                                 Estimate,
                                                 crossed_samples,
                                                 endpoint,
                                                 estimate,
                                                 one_level_samples,
                                                 two_level_samples,
)
from crl.evaluate.between_runs.designs import (  # noqa: F401
                                                 TARGET_HALF_WIDTHS,
                                                 best_design,
                                                 candidate_designs,
                                                 cheapest_design,
                                                 components_of,
                                                 design_table,
                                                 least_levels,
                                                 plan_from_pilot,
)
from crl.evaluate.between_runs.rules import (  # noqa: F401
                                                 CONTROL_LOSS,
                                                 DECISION_MARGIN,
                                                 DECISION_RULE,
                                                 ENDPOINT_CLAIMS,
                                                 GATE_RULE,
                                                 MIN_RUNS,
                                                 SR_CUBE_RANGE,
                                                 control_detected,
                                                 decide,
                                                 gap_reading,
                                                 gates,
                                                 verdict,
)
from crl.evaluate.between_runs.runs import (  # noqa: F401
                                                 CONTROL,
                                                 SEEN,
                                                 SEEN_CONTROL,
                                                 STUDY_SUITE,
                                                 UNSEEN,
                                                 Arm,
                                                 Run,
                                                 Term,
                                                 arm_rates,
                                                 flat_arm,
                                                 flip_matrix,
                                                 layout_key,
                                                 rate_matrix,
                                                 shared_layouts,
                                                 success_table,
)
from crl.evaluate.between_runs.variance import (  # noqa: F401
                                                 POWER,
                                                 Components,
                                                 Design,
                                                 decompose,
                                                 endpoint_components,
                                                 half_width,
                                                 minimum_detectable_effect,
                                                 z_value,
)
