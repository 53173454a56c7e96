"""What a pilot says about the study to run: candidate designs timed and scored by their expected half-width and
minimum detectable effect, the best within a budget and the cheapest reaching a target."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import numpy as np

from crl.evaluate.between_runs.variance import Components, Design, half_width, minimum_detectable_effect, z_value


def candidate_designs(pretrain_seeds: Sequence[int] = range(1, 7), finetune_seeds: Sequence[int] = range(1, 13),
                      layouts: Sequence[int] = (20, 40, 60)) -> list[Design]:
    return [Design(p, f, n) for p in pretrain_seeds for f in finetune_seeds for n in layouts]


def design_table(components: Mapping[str, Components | None], designs: Sequence[Design],
                 seconds: Callable[[Design], float], confidence: float = 0.95) -> list[dict]:
    """Per design: its wall time (``seconds``, e.g. ``crl.reproduce.time_model.design_seconds``) and, per endpoint
    with components, the expected half-width and the minimum detectable effect at ``POWER``."""
    rows = []
    for design in designs:
        row = {**design.__dict__, "runs_per_arm": design.runs_per_arm, "seconds": float(seconds(design)),
               "endpoints": {}}
        for name, parts in components.items():
            if parts is not None:
                row["endpoints"][name] = {"half_width": half_width(parts, design, confidence),
                                          "mde": minimum_detectable_effect(parts, design, confidence),
                                          "lower_bound": parts.lower_bound}
        rows.append(row)
    return rows


def best_design(rows: Sequence[dict], budget_s: float, endpoint_name: str = "main_effect") -> dict | None:
    """The ``design_table`` row with the narrowest ``endpoint_name`` interval within ``budget_s``, the cheaper on a
    tie; None if no design fits."""
    fits = [r for r in rows if r["seconds"] <= budget_s and endpoint_name in r["endpoints"]]
    return min(fits, key=lambda r: (round(r["endpoints"][endpoint_name]["half_width"], 6), r["seconds"]),
               default=None)


TARGET_HALF_WIDTHS = {"main_effect": 0.06, "did": 0.04}
"""The study's goal (issue 21): 95% half-widths of at most 6 pp for the main effect and 4 pp for the DiD."""


def plan_from_pilot(result: dict, seconds: Callable[[Design], float], budget_s: float,
                    designs: Sequence[Design] | None = None, confidence: float = 0.95,
                    targets: Mapping[str, float] = TARGET_HALF_WIDTHS) -> dict:
    """What a pilot (``study``'s result, or its study.json entry) says about the study to run: its variance
    components, the design table over ``designs`` (``candidate_designs()`` by default) timed by ``seconds``, the
    design that minimises the main effect's half-width within ``budget_s`` (None if none fits), and per target
    half-width the cheapest candidate reaching it with the fewest seeds and layouts any design needs for it."""
    components = components_of(result)
    rows = design_table(components, designs or candidate_designs(), seconds, confidence)
    needed = {name: {"target": target, "cheapest": cheapest_design(rows, name, target),
                     "at_least": least_levels(components[name], target, confidence) if components.get(name) else None}
              for name, target in targets.items()}
    return {"components": components, "designs": rows, "chosen": best_design(rows, budget_s), "budget_s": budget_s,
            "needed": needed}


def cheapest_design(rows: Sequence[dict], endpoint_name: str, target: float) -> dict | None:
    """The quickest ``design_table`` row whose ``endpoint_name`` half-width is at most ``target``; None if none."""
    fits = [r for r in rows if r["endpoints"].get(endpoint_name, {}).get("half_width", float("inf")) <= target]
    return min(fits, key=lambda r: r["seconds"], default=None)


def least_levels(components: Components, target: float, confidence: float = 0.95) -> dict[str, int]:
    """Per factor, the fewest levels any design needs for a ``target`` half-width: each variance part alone
    (pretrain / P, finetune / F, layout / L) must stay under (target / z)^2, however large the rest."""
    allowed = (target / z_value(confidence)) ** 2
    return {factor: max(1, int(np.ceil((part or 0.0) / allowed)))
            for factor, part in (("pretrain_seeds", components.pretrain), ("finetune_seeds", components.finetune),
                                 ("layouts", components.layout))}


def components_of(result: dict) -> dict[str, Components | None]:
    """``study``'s components back as ``Components`` (from its result or study.json), for ``design_table``."""
    return {name: None if c is None else Components.from_dict(c) for name, c in result.get("components", {}).items()}
