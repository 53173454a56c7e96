"""Where an endpoint's variance is (method of moments on runs crossed with layouts, pretrain seeds crossed with
finetune seeds) and what it makes of a design's interval: ``Components``, ``decompose``, the expected half-width
and the minimum detectable effect."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from statistics import NormalDist

import numpy as np

from crl.evaluate.between_runs.runs import Term, _same_runs

POWER = 0.80


@dataclass(frozen=True)
class Design:
    """A study design per arm: pretrain seeds x finetune seeds runs, each flying ``layouts`` shared layouts."""

    pretrain_seeds: int
    finetune_seeds: int
    layouts: int

    @property
    def runs_per_arm(self) -> int:
        return self.pretrain_seeds * self.finetune_seeds


@dataclass(frozen=True)
class Components:
    """Variance components of an endpoint's per-(run, layout) values (SR units squared), by method of moments on
    runs crossed with layouts, pretrain seeds crossed with finetune seeds (every pretrain seed is finetuned with
    the same finetune seeds, which give the same training scenes and warm-up actions under every encoder):
    ``value[p, f, l] = mean + pretrain[p] + finetune[f] + run[p, f] + layout[l] + within_run[p, f, l]``.
    ``run`` is what is a run's own (pretrain x finetune); ``finetune + run`` is the finetune-seed spread within a
    pretrain seed. ``within_run`` holds the run x layout interaction and the UAV-level noise of each layout.
    A part the data cannot separate is None: one pretrain seed leaves ``pretrain`` unmeasured (``finetune`` then
    holds ``run`` too); one finetune seed leaves ``finetune`` unmeasured (``pretrain`` then holds ``run``).
    Negative moment estimates are set to 0 and named in ``clamped``."""

    pretrain: float | None
    finetune: float | None
    run: float
    layout: float
    within_run: float
    measured: Design
    clamped: tuple[str, ...] = ()
    notes: tuple[str, ...] = field(default=())

    def parts(self, design: Design) -> dict[str, float]:
        """Each component's contribution to the variance of the estimate under ``design`` (unmeasured: 0)."""
        return {"pretrain": (self.pretrain or 0.0) / design.pretrain_seeds,
                "finetune": (self.finetune or 0.0) / design.finetune_seeds, "run": self.run / design.runs_per_arm,
                "layout": self.layout / design.layouts,
                "within_run": self.within_run / (design.runs_per_arm * design.layouts)}

    def variance(self, design: Design) -> float:
        """Variance of the endpoint's estimate under ``design``."""
        return sum(self.parts(design).values())

    @property
    def finetune_within_pretrain(self) -> float:
        """The spread of runs of one pretrain seed: the finetune seed's own effect and the run's."""
        return (self.finetune or 0.0) + self.run

    @property
    def lower_bound(self) -> bool:
        """Whether a part is unmeasured, so that projected widths are lower bounds."""
        return self.pretrain is None or self.finetune is None

    def shares(self) -> dict[str, float]:
        """Each part's share of the variance of the measured design's estimate."""
        parts = self.parts(self.measured)
        total = sum(parts.values())
        return {k: (v / total if total > 0 else float("nan")) for k, v in parts.items()}

    def to_dict(self) -> dict:
        return {"pretrain": self.pretrain, "finetune": self.finetune, "run": self.run, "layout": self.layout,
                "within_run": self.within_run, "measured": dict(self.measured.__dict__), "clamped": list(self.clamped),
                "notes": list(self.notes), "shares": self.shares()}

    @classmethod
    def from_dict(cls, c: dict) -> Components:
        return cls(c["pretrain"], c["finetune"], c["run"], c["layout"], c["within_run"], Design(**c["measured"]),
                   tuple(c["clamped"]), tuple(c["notes"]))


def _complete_grid(present: np.ndarray) -> tuple[np.ndarray, np.ndarray, str]:
    """Rows and columns of the largest complete block that keeps every finetune seed (else every pretrain seed)."""
    rows, cols = present.all(axis=1), present.all(axis=0)
    if rows.all():
        return rows, np.ones(present.shape[1], dtype=bool), ""
    if rows.any() and rows.sum() * present.shape[1] >= cols.sum() * present.shape[0]:
        return rows, np.ones(present.shape[1], dtype=bool), f"{int((~rows).sum())} incomplete pretrain seed(s) left out"
    return np.ones(present.shape[0], dtype=bool), cols, f"{int((~cols).sum())} incomplete finetune seed(s) left out"


@dataclass(frozen=True)
class _Means:
    """A complete [pretrain, finetune, layouts] block's means and effects, shared by ``decompose`` and the
    bootstrap."""

    grand: float
    pretrain: np.ndarray  # [P] effects
    finetune: np.ndarray  # [F] effects
    run: np.ndarray  # [P, F] interaction effects
    layout: np.ndarray  # [L] effects
    within_run: np.ndarray  # [P, F, L] residuals

    @classmethod
    def of(cls, v: np.ndarray) -> _Means:
        grand, runs = v.mean(), v.mean(axis=2)
        pretrain, finetune, layout = runs.mean(axis=1) - grand, runs.mean(axis=0) - grand, v.mean(axis=(0, 1)) - grand
        return cls(float(grand), pretrain, finetune, runs - pretrain[:, None] - finetune[None, :] - grand, layout,
                   v - runs[:, :, None] - layout[None, None, :])


def decompose(values: np.ndarray, present: np.ndarray | None = None) -> Components | None:
    """``Components`` of ``values`` [pretrain seeds, finetune seeds, layouts]; None with fewer than 2 runs or 2
    layouts (nothing to separate). Runs missing from the design (``present`` False) are dropped by seed."""
    values = np.asarray(values, dtype=float)
    if present is None:
        present = np.ones(values.shape[:2], dtype=bool)
    rows, cols, dropped = _complete_grid(np.asarray(present, dtype=bool))
    v = values[rows][:, cols]
    p, f, n = v.shape
    if p * f < 2 or n < 2:
        return None
    m = _Means.of(v)
    ms_within = (m.within_run ** 2).sum() / ((p * f - 1) * (n - 1))
    ms_layout = p * f * (m.layout ** 2).sum() / (n - 1)
    raw = {"pretrain": None, "finetune": None, "run": 0.0, "layout": (ms_layout - ms_within) / (p * f),
           "within_run": ms_within}
    notes = [dropped] if dropped else []
    ms_pretrain = f * n * (m.pretrain ** 2).sum() / (p - 1) if p > 1 else None
    ms_finetune = p * n * (m.finetune ** 2).sum() / (f - 1) if f > 1 else None
    if p > 1 and f > 1:
        ms_run = n * (m.run ** 2).sum() / ((p - 1) * (f - 1))
        raw.update(run=(ms_run - ms_within) / n, pretrain=(ms_pretrain - ms_run) / (f * n),
                   finetune=(ms_finetune - ms_run) / (p * n))
    elif p > 1:
        raw["pretrain"] = (ms_pretrain - ms_within) / n
        notes.append("one finetune seed: the finetune seed's effect is not measured, and each run's own spread is "
                     "counted as pretrain (projected widths are lower bounds)")
    else:
        raw["finetune"] = (ms_finetune - ms_within) / n
        notes.append("one pretrain seed: the pretrain seed's effect is not measured, and each run's own spread is "
                     "counted as finetune (projected widths are lower bounds)")
    clamped = tuple(k for k, x in raw.items() if x is not None and x < 0)
    if clamped:
        notes.append(f"negative moment estimate(s) set to 0: {', '.join(clamped)}")
    fixed = {k: (None if x is None else max(float(x), 0.0)) for k, x in raw.items()}
    return Components(fixed["pretrain"], fixed["finetune"], fixed["run"], fixed["layout"], fixed["within_run"],
                      Design(p, f, n), clamped, tuple(notes))


def endpoint_components(terms: Sequence[Term]) -> Components | None:
    """``decompose`` of an endpoint whose arms share their runs (paired), on the run-wise combination; None where
    the arms have different runs."""
    arms = {id(arm): arm for _, arm, _ in terms}
    first = next(iter(arms.values()))
    if not all(_same_runs(first, arm) for arm in arms.values()):
        return None
    return decompose(sum(coefficient * values for coefficient, _, values in terms), first.present)


def z_value(confidence: float = 0.95) -> float:
    return NormalDist().inv_cdf(1 - (1 - confidence) / 2)


def half_width(components: Components, design: Design, confidence: float = 0.95) -> float:
    """Expected half-width of the endpoint's interval under ``design`` (normal approximation)."""
    return z_value(confidence) * float(np.sqrt(components.variance(design)))


def minimum_detectable_effect(components: Components, design: Design, confidence: float = 0.95,
                              power: float = POWER) -> float:
    """The true effect that the interval excludes 0 for with probability ``power``: (z_{1-a/2} + z_power) x SE."""
    return (z_value(confidence) + NormalDist().inv_cdf(power)) * float(np.sqrt(components.variance(design)))
