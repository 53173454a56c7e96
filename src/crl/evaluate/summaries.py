"""An evaluation's metrics: per policy label over its trials (episodes resampled as groups, seeds as the spread)
and its difference against the first label, per scenario and pooled over seen and unseen scenarios."""

from __future__ import annotations

import numpy as np

from crl.config import EvaluateConfig
from crl.evaluate import metrics
from crl.evaluate.suites import Scenario


def trial_key(r: dict) -> tuple:
    return (r["scenario"], r["eval_seed"], r["episode"], r["agent"])


def episode_key(r: dict) -> tuple:
    # Shapes and weather scenarios share their layouts, so one episode index is one scene across them.
    return (r["eval_seed"], r["episode"])


def seed_key(r: dict) -> tuple:
    return (r["checkpoint_index"], r["eval_seed"])


def summarise_trials(trials: list[dict], labels: list[str], cfg: EvaluateConfig) -> dict:
    """Per policy label: metrics over its trials, and its difference against the first label."""
    options = dict(confidence=cfg.confidence, resamples=cfg.bootstrap_resamples, seed=cfg.seed)
    by_label = {label: [t for t in trials if t["policy"] == label] for label in labels}
    results = {}
    for label, rows in by_label.items():
        index: dict[tuple, int] = {}
        groups = np.array([index.setdefault(episode_key(r), len(index)) for r in rows])
        results[label] = metrics.summarise(rows, groups, seed_key, **options)
    comparisons = {}
    reference = labels[0]
    for label in labels[1:]:
        comparisons[label] = {
            name: metrics.compare(by_label[label], by_label[reference], name, trial_key, episode_key, seed_key,
                                  **options)
            for name in ("success_rate", "spl")
        }
    return {"results": results, "comparisons": comparisons, "reference": reference}


def summarise_suite(trials: list[dict], scenarios: list[Scenario], labels: list[str], cfg: EvaluateConfig) -> dict:
    out = {"scenarios": [], "pooled": {}}
    for scenario in scenarios:
        rows = [t for t in trials if t["scenario"] == scenario.name]
        out["scenarios"].append({"name": scenario.name, "label": scenario.label, "seen": scenario.seen,
                                 "count": scenario.count, "sim": scenario.sim,
                                 "transfer": [label for label in labels
                                              if any(t["transfer"] for t in rows if t["policy"] == label)],
                                 **summarise_trials(rows, labels, cfg)})
    splits = {"seen": [s.name for s in scenarios if s.seen is True],
              "unseen": [s.name for s in scenarios if s.seen is False]}
    if all(splits.values()):  # pooling only means something where a suite has both (shapes, weather)
        for split, names in splits.items():
            rows = [t for t in trials if t["scenario"] in names]
            out["pooled"][split] = {"scenarios": names, **summarise_trials(rows, labels, cfg)}
    return out
