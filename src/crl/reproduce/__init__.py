"""``reproduce(cfg)``: the whole study at one scale, written up in one ``REPORT.md``.

collect the paired dataset -> pretrain each objective (crl, rae, inv, decor) per pretrain seed
-> finetune a policy per finetune seed on each encoder (nested runs; every arm gets the same
finetune seeds) -> evaluate every suite on each run's selected policy -> REPORT.md with the
study's between-run statistics (``crl.evaluate.between_runs``).

With ``jobs`` > 1 independent stages run at once, each in a process of its own with its own torch
threads, as soon as the stages they need have finished; the time model (``makespan``) plans the
same way.

Each stage is the plain stage function (``collect``, ``pretrain``, ``finetune``, ``evaluate``)
called with a config built from the preset (the stages' own preset sections) and the
reproduce preset's reductions. A finished stage leaves ``stages/<id>.json`` holding its full
config; a rerun skips a stage whose marker holds the same config, resumes an interrupted
pretrain or finetune from its last checkpoint, and refuses a marker made with other settings.

The package: ``plan`` (arms, stages and their configs, reductions against the paper), ``time_model``
(estimates and the ``--jobs`` schedule), ``stages`` (each kind of stage: how it runs, resumes, checks its
outputs and asks for cores), ``running`` (markers and the schedule of stage processes), ``study``
(``reproduce`` itself), ``report`` (REPORT.md, with ``report_study`` for the study's sections and
``report_designs`` for what a pilot says to run). Every name of the first four is re-exported here, where
callers import it.
"""

from crl.provenance import git_commit, machine  # noqa: F401 (re-exported: tests and notebooks read them here)
from crl.reproduce.plan import (  # noqa: F401
                                MAIN_METHODS,
                                REFERENCE_POLICIES,
                                REPORT,
                                Arm,
                                Stage,
                                arms,
                                lightning_device,
                                plan,
                                reductions,
                                stage_config,
)
from crl.reproduce.running import (  # noqa: F401
                                ReproduceResult,
                                StageFailed,
                                finished,
                                outputs_problem,
                                run_stage,
                                run_stage_alone,
                                run_stages,
                                torch_threads,
)
from crl.reproduce.study import command_lines, format_plan, reproduce  # noqa: F401
from crl.reproduce.time_model import (  # noqa: F401
                                FLIGHT_FRACTION,
                                LONG_RUN_S,
                                SECONDS,
                                confirm_long_run,
                                critical_paths,
                                estimate_collect,
                                estimate_evaluate,
                                estimate_finetune,
                                estimate_pretrain,
                                makespan,
                                startable,
)
