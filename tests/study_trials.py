"""Synthetic study trials (``trials.csv`` rows) for the between-run statistics and the study report's tests."""

from __future__ import annotations

import numpy as np

from crl.evaluate.between_runs import CONTROL, SEEN, SEEN_CONTROL, UNSEEN
from crl.run_identity import Run

SCENES = (SEEN, SEEN_CONTROL, UNSEEN, CONTROL)


def synthetic_trials(arms: dict[str, dict[str, float]], pretrain_seeds=(0, 1, 2), finetune_seeds=(0, 1, 2),
                     layouts: int = 20, uavs: int = 8, run_sd: float = 0.0, layout_sd: float = 0.0,
                     deterministic: bool = False, seed: int = 0, built_in: dict[str, dict[str, float]] | None = None,
                     folder: str = "study/finetune") -> list[dict]:
    """Rows for every arm (label -> {scenario: success probability}) and run (pretrain x finetune seeds; a pretrain
    seed None names the run without ``-p``), on ``layouts`` shared layouts of ``uavs`` UAVs. A run's effect (sd
    ``run_sd``) and a layout's (sd ``layout_sd``, shared by every run, arm and scenario) shift the probability.
    ``deterministic``: the first round(p x uavs) UAVs of each layout arrive, the rest do not (no noise at all).
    ``built_in``: policies flown once, their checkpoint their own name."""
    rng = np.random.default_rng(seed)
    layout_effect = rng.normal(0, layout_sd, layouts) if layout_sd else np.zeros(layouts)
    flown = [(label, rates, p, f) for label, rates in arms.items() for p in pretrain_seeds for f in finetune_seeds]
    flown += [(label, rates, None, None) for label, rates in (built_in or {}).items()]
    trials = []
    for label, rates, p, f in flown:
        run_effect = rng.normal(0, run_sd) if run_sd else 0.0
        run = Run(label, None, 0) if f is None else Run(label, p, f)
        checkpoint = label if f is None else f"{folder}/{run.name}/policies/episode-00080.pt"
        for scenario, base in rates.items():
            for layout in range(layouts):
                probability = float(np.clip(base + run_effect + layout_effect[layout], 0, 1))
                arrived = (np.arange(uavs) < round(probability * uavs) if deterministic
                           else rng.random(uavs) < probability)
                for agent in range(uavs):
                    trials.append({"policy": label, "checkpoint": checkpoint, "scenario": scenario, "eval_seed": 0,
                                   "episode": layout, "agent": agent, "success": bool(arrived[agent]),
                                   "world": "study", "transfer": False, **run.columns()})
    return trials


def rates(cube: float, unseen: float, none: float, sphere: float | None = None) -> dict[str, float]:
    out = {SEEN: cube, UNSEEN: unseen, CONTROL: none}
    if sphere is not None:
        out[SEEN_CONTROL] = sphere
    return out
