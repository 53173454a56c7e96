"""The decision rule and the gates, fixed before the run (``DECISION_RULE``, ``GATE_RULE``): which gates a study
fails, and what its endpoints' intervals support or refute."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from crl.evaluate.between_runs.bootstrap import Estimate

DECISION_MARGIN = 0.03
"""The smallest benefit of interest (+3 pp): an interval wholly below it rules out a useful benefit."""
MIN_RUNS = 3
"""Fewer training runs per arm than this give no verdict: a between-run spread from two runs is a guess."""
SR_CUBE_RANGE = (0.10, 0.95)
"""An arm's cube success outside this range leaves too little room for shapes to move it (floor or ceiling)."""
CONTROL_LOSS = 0.15
"""SR cube of the reference arm minus that of the positive control (the same encoder fed a coarser view): an
endpoint that cannot see this loss, with its interval wholly above 0, cannot tell a representation that carries
more from one that carries less. Fixed before the imitation study (docs/world.md, "The protocol pilot")."""

DECISION_RULE = (
    "Primary endpoint, the paper's claim (table 5: CRL beats SAC + RAE on unseen shapes): the main effect "
    "SR_CRL(unseen) - SR_RAE(unseen). Secondary endpoint, the paper's explanation (the gain is specific to unseen "
    "shapes): DiD = [SR_CRL(unseen) - SR_CRL(cube)] - [SR_RAE(unseen) - SR_RAE(cube)]. Each is estimated per run "
    "pair on the layouts every run flew, with a 95% crossed bootstrap interval (pretrain seeds, finetune seeds and "
    "one shared set of layouts resampled per replicate). For each endpoint: if its interval lies wholly above 0 it "
    f"**supports** the claim (if it also lies wholly below +{100 * DECISION_MARGIN:.0f} pp, the benefit is real but "
    f"smaller than the margin); if it lies wholly below +{100 * DECISION_MARGIN:.0f} pp (the margin, the smallest "
    "benefit of interest) and reaches 0, it **refutes** a useful benefit; otherwise it is **inconclusive** at this "
    "scale.")
GATE_RULE = (
    f"No verdict at all unless every gate holds: at least {MIN_RUNS} runs per arm; neither endpoint has zero "
    f"variance; each arm's SR cube lies within {100 * SR_CUBE_RANGE[0]:.0f}-{100 * SR_CUBE_RANGE[1]:.0f}%; each "
    f"arm's f_obs = SR(no obstacles) - SR(cube) is at least the +{100 * DECISION_MARGIN:.0f} pp margin (no shape "
    "effect larger than f_obs can exist); the positive control (the reference encoder fed depth averaged over blocks, "
    f"an encoder known to carry less) was flown and the reference arm's SR cube exceeds it by at least "
    f"{100 * CONTROL_LOSS:.0f} pp with an interval wholly above 0 (else the endpoint is not shown sensitive); and "
    "the policies are flown in the world they were trained in (a transfer scene is a robustness probe). A failing "
    "gate is named in place of the verdict. The random-encoder anchor is no gate: SAC + RAE minus random is "
    "reported as a finding (does pretraining help in this world?), whichever way it comes out.")


def gates(arms: Mapping[str, dict], main: Estimate, did: Estimate, validity: dict | None = None,
          transfer: bool = False) -> list[str]:
    """Every gate the study fails, named (empty: a verdict may be given); see ``GATE_RULE``."""
    failed = ["the policies were flown in another world than the one they were trained in (transfer): a robustness "
              "probe, not the study's test"] if transfer else []
    for label, arm in arms.items():
        if arm["runs"] < MIN_RUNS:
            failed.append(f"{label} has {arm['runs']} run(s), fewer than the {MIN_RUNS} a verdict needs")
    for name, e in (("main effect", main), ("DiD", did)):
        if not np.isfinite(e.low) or e.high - e.low <= 0:
            failed.append(f"the {name} has zero variance (interval [{100 * e.low:+.1f}, {100 * e.high:+.1f}] pp)")
    low, high = SR_CUBE_RANGE
    for label, arm in arms.items():
        sr = arm["sr_cube"]["value"]
        if not low <= sr <= high:
            failed.append(f"{label}'s SR cube is {100 * sr:.1f}%, outside {100 * low:.0f}-{100 * high:.0f}%")
        f_obs = arm["f_obs"]["value"]
        if not f_obs >= DECISION_MARGIN:
            failed.append(f"{label}'s f_obs is {100 * f_obs:+.1f} pp, below the +{100 * DECISION_MARGIN:.0f} pp "
                          "margin: obstacles decide too little for a shape effect of that size to exist")
    if validity is not None:
        loss = validity.get("control_loss")
        if loss is None:
            failed.append("the positive control (the reference encoder on a coarser view) was not flown: the "
                          "endpoint's sensitivity is not shown")
        elif not validity.get("sensitive"):
            failed.append(f"the endpoint is not shown sensitive: the positive control loses "
                          f"{100 * loss['value']:+.1f} [{100 * loss['low']:+.1f}, {100 * loss['high']:+.1f}] pp on "
                          f"cube, not at least {100 * CONTROL_LOSS:.0f} pp with an interval above 0")
    return failed


def control_detected(loss: dict) -> bool:
    """``GATE_RULE``'s sensitivity check on the reference arm's SR cube minus the positive control's."""
    return bool(loss["value"] >= CONTROL_LOSS and loss["low"] > 0)


def decide(e: Estimate | dict, margin: float = DECISION_MARGIN) -> str:
    """``DECISION_RULE`` for one endpoint: supports, refutes or inconclusive."""
    low, high = (e["low"], e["high"]) if isinstance(e, dict) else (e.low, e.high)
    if low > 0:
        return "supports"
    if high < margin:
        return "refutes"
    return "inconclusive"


ENDPOINT_CLAIMS = {
    "main_effect": ("the paper's claim (CRL beats RAE on unseen shapes)", "a useful benefit of CRL on unseen shapes",
                    "RAE does better on unseen shapes"),
    "did": ("a benefit specific to unseen shapes", "a useful benefit specific to unseen shapes",
            "RAE's own gap, unseen - cube, is the larger: read each arm's gap"),
}
"""Per endpoint: what its interval above 0 supports, what one below the margin refutes, and what below 0 says."""


def _decision_text(e: Estimate, endpoint_name: str, margin: float) -> str:
    supported, refuted, below_zero = ENDPOINT_CLAIMS[endpoint_name]
    interval = f"[{100 * e.low:+.1f}, {100 * e.high:+.1f}] pp"
    decision = decide(e, margin)
    if decision == "supports":
        text = f"supports {supported}: its interval {interval} lies above 0"
        if e.high < margin:
            text += f", though wholly below +{100 * margin:.0f} pp (a real benefit, smaller than the margin)"
        return text
    if decision == "refutes":
        text = f"refutes {refuted}: its interval {interval} lies below +{100 * margin:.0f} pp"
        return text + (f" and below 0 ({below_zero})" if e.high < 0 else "")
    return f"inconclusive at this scale: its interval {interval} reaches both 0 and +{100 * margin:.0f} pp"


def verdict(main: Estimate, did: Estimate, failed: Sequence[str]) -> dict:
    """``DECISION_RULE`` on both endpoints, or no verdict where a gate fails (each failing gate named)."""
    if failed:
        return {"given": False, "primary": "no verdict", "secondary": "no verdict", "reasons": list(failed)}
    margin = DECISION_MARGIN
    return {"given": True, "primary": _decision_text(main, "main_effect", margin),
            "secondary": _decision_text(did, "did", margin), "reasons": [],
            "decisions": {"main_effect": decide(main, margin), "did": decide(did, margin)}}


def gap_reading(arms: Mapping[str, dict], reference: str, treatment: str) -> str:
    """Each arm's own shape gap with its interval, and which arm moves: an interaction where one arm's gap
    excludes 0 and the other's does not is that arm's doing, not the other's loss."""
    def moves(e: dict) -> bool:
        return e["low"] > 0 or e["high"] < 0

    parts = []
    for label in (treatment, reference):
        e = arms[label]["shape_gap"]
        parts.append(f"{label} {100 * e['value']:+.1f} [{100 * e['low']:+.1f}, {100 * e['high']:+.1f}] pp")
    text = "Each arm's own gap, SR(unseen) - SR(cube): " + "; ".join(parts) + "."
    moving = [label for label in (treatment, reference) if moves(arms[label]["shape_gap"])]
    if len(moving) == 1:
        other = reference if moving[0] == treatment else treatment
        direction = "gains on" if arms[moving[0]]["shape_gap"]["value"] > 0 else "loses on"
        text += (f" Only {moving[0]}'s gap excludes 0 (it {direction} unseen shapes); {other}'s interval contains 0, "
                 f"so any difference between the gaps comes from {moving[0]}, not from {other} changing.")
    elif not moving:
        text += " Neither arm's gap excludes 0."
    return text
