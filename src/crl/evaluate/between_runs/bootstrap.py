"""An endpoint's value with its crossed bootstrap interval (each arm's seed and run effects and one shared set of
layout effects resampled per replicate), the episodes-only interval and the nested one kept for contrast."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from crl.evaluate.between_runs.runs import Arm, Term, _same_runs, flat_arm
from crl.evaluate.between_runs.variance import _complete_grid, _Means, decompose
from crl.evaluate.metrics import percentile_interval


@dataclass
class _Effects:
    """One group of runs' estimated effects (``_Means``), each reflated so that its mean square is its
    method-of-moments variance, and how many pretrain seeds, finetune seeds and runs the group has."""

    pools: dict[str, np.ndarray]
    counts: dict[str, int]


def _reflate(effects: np.ndarray, variance: float | None) -> np.ndarray:
    effects = np.ravel(effects)
    mean_square = float(np.mean(effects ** 2)) if effects.size else 0.0
    if not variance or mean_square <= 0:
        return np.zeros(1)
    return effects * np.sqrt(variance / mean_square)


def _effects(values: np.ndarray, present: np.ndarray) -> _Effects:
    rows, cols, _ = _complete_grid(present)
    v = values[rows][:, cols]
    m, parts = _Means.of(v), decompose(values, present)
    counts = {"pretrain": int(present.any(axis=1).sum()), "finetune": int(present.any(axis=0).sum()),
              "run": int(present.sum()), "layout": v.shape[2]}
    counts["within_run"] = counts["run"] * v.shape[2]
    if parts is None:  # one run: its layouts are all there is to resample
        spread = float(np.var(m.layout, ddof=1)) if m.layout.size > 1 else 0.0
        return _Effects({"layout": _reflate(m.layout, spread)}, counts)
    return _Effects({"pretrain": _reflate(m.pretrain, parts.pretrain), "finetune": _reflate(m.finetune, parts.finetune),
                     "run": _reflate(m.run, parts.run), "layout": _reflate(m.layout, parts.layout),
                     "within_run": _reflate(m.within_run, parts.within_run)}, counts)


def _groups(terms: Sequence[Term]) -> list[tuple[Arm, np.ndarray]]:
    """The terms combined run by run: into one group where every arm has the same runs (paired), else per arm."""
    by_arm: dict[int, tuple[Arm, np.ndarray]] = {}
    for coefficient, arm, values in terms:
        _, combined = by_arm.get(id(arm), (arm, 0.0))
        by_arm[id(arm)] = (arm, combined + coefficient * values)
    groups = list(by_arm.values())
    if all(_same_runs(groups[0][0], arm) for arm, _ in groups):
        return [(groups[0][0], sum(values for _, values in groups))]
    return groups


def crossed_samples(terms: Sequence[Term], resamples: int, rng: np.random.Generator,
                    runs_fixed: bool = False) -> np.ndarray:
    """Bootstrap replicates of sum(coefficient x mean over an arm's runs and layouts) over ``terms``, minus its
    value (add the value back for an interval).

    Paired arms are combined run by run first. Per replicate: the run effects of each group are drawn with
    replacement (pretrain-seed effects, then finetune-seed effects), one shared draw of layouts picks every
    group's layout effects, and the within-run residuals are drawn afresh. Each set of effects is reflated to its
    method-of-moments variance (``decompose``; Carpenter, Goldstein & Rasbash 2003), so that the replicates' variance
    is pretrain/P + finetune/F + run/(P F) + layout/L + within_run/(P F L), the one ``Components.variance``
    projects.
    Resampling raw runs and raw layouts instead (the pigeonhole bootstrap, Owen 2007) counts the within-run noise
    about three times over. ``runs_fixed``: layouts and within-run noise only (an episodes-only interval)."""
    groups = [_effects(values, arm.present) for arm, values in _groups(terms)]
    layout_picks = rng.integers(0, terms[0][2].shape[-1], size=(resamples, terms[0][2].shape[-1]))
    total = np.zeros(resamples)
    for group in groups:
        for part, pool in group.pools.items():
            if (runs_fixed and part not in ("layout", "within_run")) or not pool.any():
                continue
            draws = group.counts[part]
            if part == "layout":
                total += pool[layout_picks].mean(axis=1)
            elif draws > LARGE_DRAW:  # the mean of this many draws from a centred pool is normal to the eye
                total += rng.normal(0.0, float(np.sqrt(np.mean(pool ** 2) / draws)), resamples)
            else:
                total += pool[rng.integers(0, pool.size, size=(resamples, draws))].mean(axis=1)
    return total


LARGE_DRAW = 400
"""Above this many draws per replicate (within-run residuals: runs x layouts), their mean is drawn from its normal
limit instead: the same variance, a tenth of the time."""


def two_level_samples(values: np.ndarray, resamples: int, rng: np.random.Generator) -> np.ndarray:
    """The nested scheme, for contrast: bootstrap means of ``values`` [runs, layouts] drawing runs with replacement,
    then for each drawn run its own layouts with replacement. It treats layouts as nested in runs, so a layout's
    difficulty, shared by every run, is averaged away: with layout effects it understates the interval."""
    values = np.asarray(values, dtype=float)
    runs, layouts = values.shape
    run_picks = rng.integers(0, runs, size=(resamples, runs))
    layout_picks = rng.integers(0, layouts, size=(resamples, runs, layouts))
    return values[run_picks[:, :, None], layout_picks].mean(axis=(1, 2))


def one_level_samples(values: np.ndarray, resamples: int, rng: np.random.Generator) -> np.ndarray:
    """Bootstrap means resampling layouts only, runs held fixed: what an episodes-only interval measures."""
    values = np.asarray(values, dtype=float)
    picks = rng.integers(0, values.shape[1], size=(resamples, values.shape[1]))
    return values.mean(axis=0)[picks].mean(axis=1)


def _nested_samples(terms: Sequence[Term], resamples: int, rng: np.random.Generator) -> np.ndarray:
    """``two_level_samples`` of an endpoint: of the run-wise combination of paired arms, else per arm, summed."""
    return sum(two_level_samples(values[arm.present], resamples, rng) for arm, values in _groups(terms))


@dataclass
class Estimate:
    """An endpoint: its value, its crossed 95% interval (``low``, ``high``: the one the report uses), the
    episodes-only interval (runs fixed, layouts resampled: within-run only) and the nested one (for contrast)."""

    value: float
    low: float
    high: float
    runs: int
    layouts: int
    one_level_low: float
    one_level_high: float
    nested_low: float = float("nan")
    nested_high: float = float("nan")

    def to_dict(self) -> dict:
        return dict(self.__dict__)

    @property
    def half_width(self) -> float:
        return (self.high - self.low) / 2


def endpoint(terms: Sequence[Term], confidence: float = 0.95, resamples: int = 2000, seed: int = 0) -> Estimate:
    """The value of sum(coefficient x arm mean) over ``terms`` with its crossed, episodes-only and nested
    intervals (each from its own stream of ``seed``, so one does not change with another)."""
    value = sum(coefficient * float(np.mean(values[arm.present])) for coefficient, arm, values in terms)
    crossed = value + crossed_samples(terms, resamples, np.random.default_rng([seed, 0]))
    within = value + crossed_samples(terms, resamples, np.random.default_rng([seed, 1]), runs_fixed=True)
    nested = _nested_samples(terms, resamples, np.random.default_rng([seed, 2]))
    return Estimate(float(value), *percentile_interval(crossed, confidence),
                    min(int(arm.present.sum()) for _, arm, _ in terms), terms[0][2].shape[-1],
                    *percentile_interval(within, confidence), *percentile_interval(nested, confidence))


def estimate(values: np.ndarray, confidence: float = 0.95, resamples: int = 2000, seed: int = 0) -> Estimate:
    """Mean of ``values`` [runs, layouts] with its crossed interval (and the episodes-only and nested ones)."""
    arm = flat_arm(values)
    return endpoint([(1.0, arm, arm.rates["values"])], confidence, resamples, seed)
