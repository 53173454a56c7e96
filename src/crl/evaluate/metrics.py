"""Metrics over per-UAV trial records (paper 4.2): pure functions of the records, no state.

A trial is one UAV in one episode, a mapping with at least ``outcome``, ``path_length`` (p, m),
``flight_time`` (s) and ``start_goal_distance`` (l, m), as ``MultiUAVEnv.records()`` gives them.

- success: the UAV arrived within the arrival radius, without a crash, within the step limit
  (the env's ``arrived`` outcome means exactly that);
- SPL = mean_i S_i * l_i / max(p_i, l_i) over all trials (Anderson et al. 2018);
- extra distance p - l and average velocity p / time, over the successful trials only: a crashed
  flight has no "extra" distance to its goal, and its speed up to the crash says little.

Means and standard deviations are over trials; ``over_groups`` repeats a metric per group
(a seed) and gives the mean and spread of the group values. Standard deviations are sample
ones (ddof=1). Intervals are percentile bootstraps that resample whole groups (episodes): the
UAVs of one episode share a scene and interact, so their trials are not independent.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import numpy as np

OUTCOMES = ("arrived", "obstacle", "uav", "floor", "out_of_volume", "timeout")
"""What ends a trial: arrival, one of the four crash kinds, or the step limit."""

Records = Sequence[Mapping]


def successes(records: Records) -> np.ndarray:
    """1.0 for each trial that arrived, else 0.0."""
    return np.array([float(r["outcome"] == "arrived") for r in records])


def spl_terms(records: Records) -> np.ndarray:
    """S_i * l_i / max(p_i, l_i) per trial."""
    out = np.zeros(len(records))
    for i, r in enumerate(records):
        if r["outcome"] == "arrived":
            straight = float(r["start_goal_distance"])
            out[i] = straight / max(float(r["path_length"]), straight)
    return out


def extra_distances(records: Records) -> np.ndarray:
    """p - l per trial; NaN for trials that did not arrive."""
    return np.array([float(r["path_length"]) - float(r["start_goal_distance"]) if r["outcome"] == "arrived"
                     else np.nan for r in records])


def average_velocities(records: Records) -> np.ndarray:
    """p / flight time per trial (m/s); NaN for trials that did not arrive."""
    return np.array([float(r["path_length"]) / float(r["flight_time"])
                     if r["outcome"] == "arrived" and float(r["flight_time"]) > 0 else np.nan for r in records])


def success_rate(records: Records) -> float:
    return mean_std(successes(records))[0]


def spl(records: Records) -> float:
    return mean_std(spl_terms(records))[0]


def outcome_breakdown(records: Records) -> dict[str, float]:
    """Fraction of trials per outcome (arrived, each crash kind, timeout); sums to 1."""
    n = len(records)
    counts = {kind: 0 for kind in OUTCOMES}
    for r in records:
        if r["outcome"] not in counts:
            raise ValueError(f"trial outcome {r['outcome']!r} is not one of {OUTCOMES}")
        counts[r["outcome"]] += 1
    return {kind: (count / n if n else float("nan")) for kind, count in counts.items()}


def mean_std(values: np.ndarray) -> tuple[float, float]:
    """Mean and sample std of the finite values; (NaN, NaN) if there are none, std 0 for one."""
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    if values.size == 0:
        return float("nan"), float("nan")
    std = float(values.std(ddof=1)) if values.size > 1 else 0.0
    return float(values.mean()), std


METRICS: dict[str, Callable[[Records], np.ndarray]] = {
    "success_rate": successes,
    "spl": spl_terms,
    "extra_distance": extra_distances,
    "avg_velocity": average_velocities,
}
"""Per-trial values of each metric; the metric of a set of trials is the mean of its finite values."""


def _group_sums(values: np.ndarray, groups: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Per group: sum of the finite values and how many there are."""
    values = np.asarray(values, dtype=float)
    if groups is None:
        groups = np.arange(len(values))
    _, index = np.unique(np.asarray(groups), return_inverse=True)
    finite = np.isfinite(values)
    sums = np.bincount(index, weights=np.where(finite, values, 0.0))
    counts = np.bincount(index, weights=finite.astype(float))
    return sums, counts


def percentile_interval(samples: np.ndarray, confidence: float) -> tuple[float, float]:
    """The central ``confidence`` share of bootstrap ``samples``."""
    alpha = (1 - confidence) / 2
    return float(np.quantile(samples, alpha)), float(np.quantile(samples, 1 - alpha))


def bootstrap_interval(values: np.ndarray, groups: np.ndarray | None = None, confidence: float = 0.95,
                       resamples: int = 2000, seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean of ``values`` (NaN ignored).

    With ``groups``, whole groups are resampled (a cluster bootstrap) and the statistic is the
    pooled mean of the resampled trials.
    """
    sums, counts = _group_sums(values, groups)
    if counts.sum() == 0:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, len(sums), size=(resamples, len(sums)))
    with np.errstate(invalid="ignore", divide="ignore"):
        means = sums[picks].sum(axis=1) / counts[picks].sum(axis=1)
    return percentile_interval(means[np.isfinite(means)], confidence)


def paired_difference(a: np.ndarray, b: np.ndarray, groups: np.ndarray | None = None, confidence: float = 0.95,
                      resamples: int = 2000, seed: int = 0) -> tuple[float, float, float]:
    """mean(a) - mean(b) and its percentile bootstrap interval, ``a[i]`` and ``b[i]`` from the same trial.

    Both methods met the same episodes, so one resample of the groups is applied to both; the
    interval is of the paired difference, narrower than two separate intervals suggest.
    """
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.shape != b.shape:
        raise ValueError(f"paired values must have the same shape, got {a.shape} and {b.shape}")
    sums_a, counts_a = _group_sums(a, groups)
    sums_b, counts_b = _group_sums(b, groups)
    with np.errstate(invalid="ignore", divide="ignore"):
        point = sums_a.sum() / counts_a.sum() - sums_b.sum() / counts_b.sum()
        rng = np.random.default_rng(seed)
        picks = rng.integers(0, len(sums_a), size=(resamples, len(sums_a)))
        diffs = (sums_a[picks].sum(axis=1) / counts_a[picks].sum(axis=1)
                 - sums_b[picks].sum(axis=1) / counts_b[picks].sum(axis=1))
    diffs = diffs[np.isfinite(diffs)]
    if diffs.size == 0:
        return float(point), float("nan"), float("nan")
    return (float(point), *percentile_interval(diffs, confidence))


def over_groups(records: Records, key: Callable[[Mapping], object]) -> dict[str, dict[str, float]]:
    """Each metric computed per group (e.g. per seed), then mean and sample std of the group values."""
    grouped: dict[object, list[Mapping]] = {}
    for r in records:
        grouped.setdefault(key(r), []).append(r)
    out = {}
    for name, per_trial in METRICS.items():
        values = np.array([mean_std(per_trial(rs))[0] for rs in grouped.values()])
        mean, std = mean_std(values)
        out[name] = {"mean": mean, "std": std, "groups": int(np.isfinite(values).sum())}
    return out


def summarise(records: Records, groups: np.ndarray | None = None, seed_key: Callable[[Mapping], object] | None = None,
              confidence: float = 0.95, resamples: int = 2000, seed: int = 0) -> dict:
    """Every metric of a set of trials: mean/std over trials, a bootstrap interval, the outcome
    breakdown and, with ``seed_key``, mean/std over seeds. Plain data, ready for JSON."""
    summary: dict = {"trials": len(records), "successful_trials": int(successes(records).sum())}
    for name, per_trial in METRICS.items():
        values = per_trial(records)
        mean, std = mean_std(values)
        low, high = bootstrap_interval(values, groups, confidence, resamples, seed)
        summary[name] = {"mean": mean, "std": std, "ci_low": low, "ci_high": high}
    summary["outcomes"] = outcome_breakdown(records)
    if seed_key is not None:
        summary["over_seeds"] = over_groups(records, seed_key)
    return summary


def compare(a: Records, b: Records, metric: str, trial_key: Callable[[Mapping], object],
            group_key: Callable[[Mapping], object], seed_key: Callable[[Mapping], object] | None = None,
            confidence: float = 0.95, resamples: int = 2000, seed: int = 0) -> dict:
    """``metric`` of ``a`` minus that of ``b`` on the trials both flew, with a paired bootstrap interval.

    ``trial_key`` names a trial (scenario, episode, UAV); records of one side sharing a key (its
    training seeds) are averaged first. ``group_key`` is the resampling unit (an episode).
    With ``seed_key`` the difference is also taken per seed and its mean/std over seeds given.
    """
    per_trial = METRICS[metric]

    def by_trial(records: Records) -> dict:
        values: dict[object, list[float]] = {}
        groups: dict[object, object] = {}
        for record, value in zip(records, per_trial(records)):
            key = trial_key(record)
            values.setdefault(key, []).append(value)
            groups[key] = group_key(record)
        return {k: (np.nanmean(v) if np.isfinite(v).any() else np.nan) for k, v in values.items()}, groups

    values_a, groups_a = by_trial(a)
    values_b, _ = by_trial(b)
    keys = [k for k in values_a if k in values_b]
    out = {"metric": metric, "trials": len(keys)}
    if not keys:
        return {**out, "difference": float("nan"), "ci_low": float("nan"), "ci_high": float("nan")}
    index: dict[object, int] = {}
    group_ids = np.array([index.setdefault(groups_a[k], len(index)) for k in keys])
    difference, low, high = paired_difference(np.array([values_a[k] for k in keys]),
                                              np.array([values_b[k] for k in keys]),
                                              group_ids, confidence, resamples, seed)
    out.update(difference=difference, ci_low=low, ci_high=high)
    if seed_key is not None:
        seeds_a = {s: [r for r in a if seed_key(r) == s] for s in {seed_key(r) for r in a}}
        seeds_b = {s: [r for r in b if seed_key(r) == s] for s in {seed_key(r) for r in b}}
        diffs = np.array([mean_std(per_trial(seeds_a[s]))[0] - mean_std(per_trial(seeds_b[s]))[0]
                          for s in seeds_a if s in seeds_b])
        mean, std = mean_std(diffs)
        out["over_seeds"] = {"mean": mean, "std": std, "groups": int(np.isfinite(diffs).sum())}
    return out
