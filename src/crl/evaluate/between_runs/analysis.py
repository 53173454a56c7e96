"""``study``: one pair of arms compared on the layouts every run flew: per-run table, per-arm estimates, the main
effect and the DiD with their variance components, the validity anchors, the gates and the verdict."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import replace

import numpy as np

from crl.evaluate.between_runs.bootstrap import endpoint
from crl.evaluate.between_runs.rules import control_detected, gates, verdict
from crl.evaluate.between_runs.runs import (
    CONTROL,
    SEEN,
    SEEN_CONTROL,
    UNSEEN,
    Arm,
    Term,
    _same_runs,
    arm_rates,
    shared_layouts,
    success_table,
)
from crl.evaluate.between_runs.variance import endpoint_components
from crl.evaluate.paper import arm_method

RANDOM_ARM, SEEKER, SCRIPTED, ORACLE, POSITIVE_CONTROL = "random", "seeker", "scripted", "oracle", "control"
"""The validity anchors: a policy on a frozen randomly initialised encoder and the obstacle-blind seeker (lower
anchors), the hand-written avoider and the privileged oracle (upper anchors: the headroom), and the positive
control (the reference encoder on a coarser view, label ``control-...``: the gate on the endpoint's sensitivity)."""


ARM_ENDPOINTS = {"sr_cube": ((1, SEEN),), "sr_unseen": ((1, UNSEEN),), "sr_no_obstacles": ((1, CONTROL),),
                 "shape_gap": ((1, UNSEEN), (-1, SEEN)), "f_obs": ((1, CONTROL), (-1, SEEN)),
                 "sr_sphere": ((1, SEEN_CONTROL),), "sphere_gap": ((1, SEEN_CONTROL), (-1, SEEN))}
"""An arm's estimates as combinations of its scenarios' rates."""


def _arm_terms(arm: Arm, name: str, sign: float = 1.0) -> list[Term]:
    return [(sign * c, arm, arm.rates[s]) for c, s in ARM_ENDPOINTS[name]]


def _available(arm: Arm, name: str) -> bool:
    return all(s in arm.rates for _, s in ARM_ENDPOINTS[name])


def arm_statistics(arm: Arm, options: dict) -> dict:
    """Every estimate of one arm (crossed intervals), the flip rate included; sphere ones where it was flown."""
    out = {"runs": int(arm.present.sum())}
    for name in ARM_ENDPOINTS:
        if _available(arm, name):
            out[name] = endpoint(_arm_terms(arm, name), **options).to_dict()
    out["flip_rate"] = endpoint([(1.0, arm, arm.flips)], **options).to_dict()
    return out


def _truthy(value) -> bool:
    return value is True or str(value) == "True"


def study(trials: Sequence[Mapping], reference: str, treatment: str | None,
          confidence: float = 0.95, resamples: int = 2000, seed: int = 0) -> dict:
    """Per-run table, per-arm estimates, the main effect and the DiD of ``treatment`` against ``reference``
    (policy labels), their variance components, the validity anchors, the gates and the verdict, all on the
    layouts every run flew in the cube, unseen and no-obstacle scenes (and the sphere where every run flew it).

    Without ``treatment`` trials (a world being calibrated: SAC + RAE and the anchors alone) there is nothing to
    compare, and the result is that error with a ``world_check``: the reference arm's estimates and the anchors."""
    trials = list(trials)
    tables = {label: success_table(trials, label) for label in (reference, treatment) if label}
    flown = [table for table in tables.values() if table]
    if not tables.get(reference):
        return {"error": f"no trials of {reference!r} and {treatment!r} to compare"}
    scenarios = [SEEN, UNSEEN, CONTROL]
    if all(SEEN_CONTROL in scenes for table in flown for scenes in table.values()):
        scenarios.append(SEEN_CONTROL)
    layouts = sorted(set.intersection(*[set(shared_layouts(t, scenarios)) for t in flown]))
    if not layouts:
        return {"error": "no layouts shared by every run in the cube, unseen and no-obstacle scenes"}
    options = dict(confidence=confidence, resamples=resamples, seed=seed)
    arms = {label: arm_rates(table, label, scenarios, layouts) for label, table in tables.items() if table}
    if len(arms) < 2:
        arm = arms[reference]
        return {"error": f"no trials of a {treatment or 'crl'!r} arm to compare with {reference!r}",
                "world_check": {"layouts": len(layouts), "arms": {reference: arm_statistics(arm, options)},
                                "anchors": anchors(trials, arm, layouts, scenarios, options)}}
    per_run = []
    for label, arm in arms.items():
        rows = {name: arm.per_run(sum(c * v for c, _, v in _arm_terms(arm, name)))
                for name in ARM_ENDPOINTS if _available(arm, name)}
        flips = arm.per_run(arm.flips)
        for i, run in enumerate(arm.runs):
            per_run.append({"arm": label, "pretrain_seed": run.pretrain_seed, "finetune_seed": run.finetune_seed,
                            **{name: float(values[i]) for name, values in rows.items()}, "flip_rate": float(flips[i])})
    t, r = paired_view(arms[treatment], arms[reference])
    endpoints = {"main_effect": [(1.0, t, t.rates[UNSEEN]), (-1.0, r, r.rates[UNSEEN])],
                 "did": _arm_terms(t, "shape_gap") + _arm_terms(r, "shape_gap", -1.0),
                 "seen_effect": [(1.0, t, t.rates[SEEN]), (-1.0, r, r.rates[SEEN])]}
    estimates = {name: endpoint(terms, **options) for name, terms in endpoints.items()}
    components = {name: endpoint_components(terms) for name, terms in endpoints.items() if name != "seen_effect"}
    for label, arm in arms.items():
        for name in ("sr_cube", "sr_unseen"):
            components[f"{name}:{label}"] = endpoint_components(_arm_terms(arm, name))
    arm_stats = {label: arm_statistics(arm, options) for label, arm in arms.items()}
    flown = [trial for trial in trials if trial["policy"] in (reference, treatment)]
    transfer = any(_truthy(trial.get("transfer")) for trial in flown)
    validity = anchors(trials, r, layouts, scenarios, options)
    failed = gates(arm_stats, estimates["main_effect"], estimates["did"], validity, transfer)
    return {"reference": reference, "treatment": treatment, "layouts": len(layouts), "scenarios": scenarios,
            "paired": _same_runs(t, r), "confidence": confidence, "arms": arm_stats, "per_run": per_run,
            **{name: e.to_dict() for name, e in estimates.items()},
            "components": {name: (c.to_dict() if c else None) for name, c in components.items()},
            "anchors": validity, "gates": failed,
            "worlds": sorted({str(trial["world"]) for trial in flown if trial.get("world")}),
            "transfer": transfer,
            "verdict": verdict(estimates["main_effect"], estimates["did"], failed)}


def paired_view(a: Arm, b: Arm) -> tuple[Arm, Arm]:
    """Two arms trained on the same seeds, restricted to the runs both have (a run that diverged in one arm drops
    its pair), so that they stay paired; arms on other seeds, or sharing fewer than 2 runs, as they are."""
    if (a.pretrain_seeds, a.finetune_seeds) != (b.pretrain_seeds, b.finetune_seeds):
        return a, b
    common = a.present & b.present
    if common.sum() < 2 or (np.array_equal(common, a.present) and np.array_equal(common, b.present)):
        return a, b
    return replace(a, present=common), replace(b, present=common)


def anchor_labels(labels: Sequence[str]) -> dict[str, str | None]:
    """Which flown label is each anchor (None: not flown): the random-encoder arm, the seeker, the scripted."""
    main = [label for label in labels if not label.endswith("-last")]
    return {**{arm: next((label for label in main if arm_method(label) == arm), None)
               for arm in (RANDOM_ARM, POSITIVE_CONTROL)},
            **{name: name if name in main else None for name in (SEEKER, SCRIPTED, ORACLE)}}


def anchors(trials: Sequence[Mapping], reference: Arm, layouts: Sequence[tuple],
            scenarios: Sequence[str], options: dict) -> dict:
    """The anchors (``anchor_labels``) on the study's layouts, each with SR cube, f_obs, SR(sphere) - SR(cube) and
    the flip rate; the reference arm's SR cube minus the positive control's (the gate) and minus the random
    encoder's (a finding). Which were not flown (or not on these layouts) is listed."""
    labels = anchor_labels(list(dict.fromkeys(trial["policy"] for trial in trials)))
    rows, missing = {}, []
    for name, label in labels.items():
        table = success_table(trials, label) if label else {}
        if not table or set(layouts) - set(shared_layouts(table, scenarios)):
            missing.append(name)
            continue
        arm = arm_rates(table, label, scenarios, layouts)
        rows[name] = {"label": label, "arm": arm, **arm_statistics(arm, options)}
    def below_reference(name: str) -> dict | None:
        if name not in rows:
            return None
        terms = _arm_terms(reference, "sr_cube") + _arm_terms(rows[name]["arm"], "sr_cube", -1.0)
        return endpoint(terms, **options).to_dict()

    control_loss = below_reference(POSITIVE_CONTROL)
    return {"rows": {name: {k: v for k, v in row.items() if k != "arm"} for name, row in rows.items()},
            "missing": missing, "random_difference": below_reference(RANDOM_ARM), "control_loss": control_loss,
            "sensitive": None if control_loss is None else control_detected(control_loss)}
