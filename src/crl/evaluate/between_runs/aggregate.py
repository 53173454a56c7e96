"""rliable's outputs (Agarwal et al. 2021, "Deep RL at the Edge of the Statistical Precipice") by its definitions,
in numpy: the interquartile mean over runs x tasks, probability of improvement, performance profiles, each with a
stratified bootstrap interval (runs resampled within each task). rliable itself pins arch and pandas below what
this project's ranges resolve to, so the formulas live here and are tested against its numbers on a fixed array.

Scores are ``[runs, tasks]`` matrices; here a task is a scene (cube, sphere, unseen shapes) and a score a run's
success rate there. These intervals resample runs only, holding the test layouts fixed: the study's crossed
interval (``bootstrap``) is the one its decision reads."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

TASKS = (("sr_cube", "cube"), ("sr_sphere", "sphere"), ("sr_unseen", "unseen shapes"))
"""The per-run scores a study's arms are compared on, as rliable's tasks."""
PROFILE_TAUS = np.linspace(0.0, 1.0, 21)


def iqm(scores: np.ndarray) -> float:
    """Interquartile mean of every run x task score: the mean of the middle half, ``floor(n / 4)`` cut from each
    end (``scipy.stats.trim_mean(scores, 0.25, axis=None)``, rliable's ``aggregate_iqm``)."""
    flat = np.sort(np.asarray(scores, dtype=float).ravel())
    cut = int(0.25 * flat.size)
    return float(flat[cut:flat.size - cut].mean())


def probability_of_improvement(x: np.ndarray, y: np.ndarray) -> float:
    """P(X > Y), averaged over tasks: per task the share of (run of x, run of y) pairs where x scores higher, ties
    counting half (the Mann-Whitney U statistic over ``n_x n_y``, rliable's ``probability_of_improvement``)."""
    x, y = np.atleast_2d(np.asarray(x, dtype=float)), np.atleast_2d(np.asarray(y, dtype=float))
    per_task = [((a[:, None] > b[None, :]).mean() + 0.5 * (a[:, None] == b[None, :]).mean())
                for a, b in zip(x.T, y.T)]
    return float(np.mean(per_task))


def score_distribution(scores: np.ndarray, taus: np.ndarray = PROFILE_TAUS) -> np.ndarray:
    """The performance profile: for each threshold tau, the share of runs scoring above it, averaged over tasks
    (rliable's ``run_score_distributions``)."""
    scores = np.asarray(scores, dtype=float)
    return np.array([(scores > tau).mean(axis=0).mean() for tau in taus])


def stratified_bootstrap(statistic: Callable[..., float | np.ndarray], matrices: list[np.ndarray],
                         resamples: int = 2000, confidence: float = 0.95, seed: int = 0) -> tuple:
    """Percentile interval of ``statistic(*matrices)``: each matrix's runs resampled with replacement, within each
    task and independently of the other matrices (rliable's ``StratifiedIndependentBootstrap``)."""
    rng = np.random.default_rng(seed)
    draws = []
    for _ in range(resamples):
        resampled = []
        for matrix in matrices:
            runs, tasks = matrix.shape
            rows = rng.integers(0, runs, size=(runs, tasks))
            resampled.append(np.take_along_axis(matrix, rows, axis=0))
        draws.append(statistic(*resampled))
    tail = 100 * (1 - confidence) / 2
    low, high = np.percentile(np.asarray(draws, dtype=float), [tail, 100 - tail], axis=0)
    return low, high


def arm_scores(result: dict) -> dict[str, np.ndarray]:
    """Each arm's ``[runs, tasks]`` matrix of a ``study`` result's per-run success rates (``TASKS``)."""
    tasks = [key for key, _ in TASKS if all(key in row for row in result["per_run"])]
    return {arm: np.array([[row[key] for key in tasks] for row in result["per_run"] if row["arm"] == arm])
            for arm in result["arms"]}


def rliable_summary(result: dict, resamples: int = 2000, confidence: float = 0.95, seed: int = 0) -> dict:
    """IQM per arm and P(treatment > reference) with stratified bootstrap intervals, and each arm's performance
    profile with its band, from a ``study`` result (its first arm is the reference)."""
    scores = arm_scores(result)
    arms = list(scores)
    out = {"tasks": [name for key, name in TASKS if all(key in row for row in result["per_run"])],
           "confidence": confidence, "resamples": resamples, "taus": PROFILE_TAUS.tolist(), "arms": {}}
    for arm, matrix in scores.items():
        low, high = stratified_bootstrap(iqm, [matrix], resamples, confidence, seed)
        band = stratified_bootstrap(score_distribution, [matrix], resamples, confidence, seed)
        out["arms"][arm] = {"runs": int(matrix.shape[0]), "iqm": {"value": iqm(matrix), "low": float(low),
                                                                   "high": float(high)},
                            "profile": {"value": score_distribution(matrix).tolist(), "low": band[0].tolist(),
                                        "high": band[1].tolist()}}
    if len(arms) >= 2:
        reference, treatment = arms[0], arms[1]
        low, high = stratified_bootstrap(probability_of_improvement, [scores[treatment], scores[reference]],
                                         resamples, confidence, seed)
        out["improvement"] = {"of": treatment, "over": reference, "low": float(low), "high": float(high),
                              "value": probability_of_improvement(scores[treatment], scores[reference])}
    return out
