"""Statistics that count training runs: the study's endpoints with crossed bootstrap intervals, the variance
decomposition that sizes a design, and the gated verdict.

A method's success on a scene varies far more between training runs (~7-25 pp) than between test episodes of
one run (~2 pp), so an interval over episodes of one network says that two networks differ, not two methods.
Every run flies the same layouts (starts, goals and obstacle positions, shared by every scenario), so layouts
are crossed with runs: a hard layout is hard for every run; and every pretrain seed is finetuned with the same
finetune seeds (the same training scenes), so finetune seeds are crossed with pretrain seeds. The interval
resamples, per replicate, each arm's pretrain-seed, finetune-seed and run effects (paired arms first combined
run by run) and one shared set of layout effects for every run and arm, each reflated to its method-of-moments
variance (``crossed_samples``, ``decompose``). Drawing layouts afresh within each run (the nested scheme, kept
for contrast) averages a layout's difficulty away over runs and understates the interval.

Per run and layout, SR(scenario) = share of the layout's UAVs that arrived. The endpoints:
- main effect = SR_CRL(unseen) - SR_RAE(unseen): the paper's claim (table 5), the primary endpoint;
- DiD = [SR_CRL(unseen) - SR_CRL(cube)] - [SR_RAE(unseen) - SR_RAE(cube)]: whether the gain is specific to
  unseen shapes (the paper's explanation), the secondary endpoint;
- per arm: the shape gap SR(unseen) - SR(cube); f_obs = SR(no obstacles) - SR(cube), how much of the outcome
  obstacles decide at all, which bounds any shape effect; SR(sphere) - SR(cube), a seen-shape control that
  should be near 0; the flip rate, the share of (layout, UAV) trials whose success differs between cube and
  unseen.

Everything here is a pure function of trial records (``crl evaluate``'s ``trials.csv``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from statistics import NormalDist

import numpy as np

from crl.evaluate.metrics import percentile_interval
from crl.evaluate.paper import arm_method
from crl.sim.builtin_policies import BUILT_IN_POLICIES

STUDY_SUITE = "generalisation"
"""The suite the study's question is answered on (``crl.evaluate.suites``)."""
SEEN, UNSEEN, CONTROL, SEEN_CONTROL = "cube", "mixed", "no-obstacles", "sphere"
DECISION_MARGIN = 0.03
"""The smallest benefit of interest (+3 pp): an interval wholly below it rules out a useful benefit."""
MIN_RUNS = 3
"""Fewer training runs per arm than this give no verdict: a between-run spread from two runs is a guess."""
SR_CUBE_RANGE = (0.10, 0.95)
"""An arm's cube success outside this range leaves too little room for shapes to move it (floor or ceiling)."""
SEPARATION = 0.15
"""SR cube of SAC + RAE minus that of a frozen random encoder's policy: a world that separates them by less
cannot tell a representation from none."""
POWER = 0.80
RANDOM_ARM, SEEKER, SCRIPTED = "random", "seeker", "scripted"
"""The validity anchors: a policy on a frozen randomly initialised encoder and the obstacle-blind seeker (lower
anchors), the hand-written avoider (upper anchor)."""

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
    "effect larger than f_obs can exist); and, where the random-encoder anchor was flown, SAC + RAE's SR cube exceeds "
    f"it by at least {100 * SEPARATION:.0f} pp (else the world is not discriminating); and the policies are flown "
    "in the world they were trained in (a transfer scene is a robustness probe). A failing gate is named in place "
    "of the verdict.")


@dataclass(frozen=True)
class Run:
    """One trained network: its arm and the seeds that made it (the pairing key across arms)."""

    arm: str
    pretrain_seed: int | None
    finetune_seed: int

    @property
    def key(self) -> tuple:
        return (self.pretrain_seed, self.finetune_seed)


def run_name(arm: str, pretrain_seed: int | None, finetune_seed: int) -> str:
    """A run's folder name: ``crl-frozen-p0-f2`` (no ``-p`` for an arm without pretraining)."""
    return arm + ("" if pretrain_seed is None else f"-p{pretrain_seed}") + f"-f{finetune_seed}"


def parse_run_name(name: str) -> Run | None:
    """``run_name`` backwards; None for a folder not named that way."""
    head, _, finetune = name.rpartition("-f")
    if not head or not finetune.isdigit():
        return None
    arm, _, pretrain = head.rpartition("-p")
    if arm and pretrain.isdigit():
        return Run(arm, int(pretrain), int(finetune))
    return Run(head, None, int(finetune))


def run_folder(checkpoint: str) -> str:
    """A finetune run folder from one of its policy files (``policy.pt`` or ``policies/episode-N.pt``)."""
    path = Path(checkpoint)
    return str(path.parent.parent if path.parent.name == "policies" else path.parent)


def layout_key(trial: Mapping) -> tuple:
    return (int(trial["eval_seed"]), int(trial["episode"]))


def _success(trial: Mapping) -> float:
    value = trial["success"]
    return float(value if not isinstance(value, str) else value == "True")


def run_of(trial: Mapping, runs: Mapping[str, Run]) -> Run:
    """The run that flew ``trial``: a built-in policy is one run of its own; a checkpoint's run folder is looked up
    in ``runs`` (folder -> run) as written, then by its folder name (``trials.csv`` may store the path relative to
    the evaluation folder, or the study folder may have moved), then read from the name itself."""
    checkpoint = str(trial["checkpoint"])
    if checkpoint in BUILT_IN_POLICIES:
        return Run(str(trial["policy"]), None, 0)
    folder = run_folder(checkpoint)
    if folder in runs:
        return runs[folder]
    name = Path(folder).name
    by_name = [run for path, run in runs.items() if Path(path).name == name]
    run = by_name[0] if len(by_name) == 1 else parse_run_name(name)
    if run is None:
        raise ValueError(f"trial checkpoint {checkpoint!r} is in no known run folder and {name!r} is not a run name")
    return run


def success_table(trials: Sequence[Mapping], policy: str, runs: Mapping[str, Run]) -> dict:
    """{run: {scenario: {layout: [success per UAV, in agent order]}}} for one policy label."""
    table: dict = {}
    found: dict[str, Run] = {}  # run_of per checkpoint, not per trial
    for trial in trials:
        if trial["policy"] != policy:
            continue
        checkpoint = str(trial["checkpoint"])
        if checkpoint not in found:
            found[checkpoint] = run_of(trial, runs)
        run = found[checkpoint]
        per_layout = table.setdefault(run, {}).setdefault(trial["scenario"], {})
        per_layout.setdefault(layout_key(trial), {})[int(trial["agent"])] = _success(trial)
    return {run: {scenario: {layout: [agents[a] for a in sorted(agents)] for layout, agents in layouts.items()}
                  for scenario, layouts in scenarios.items()} for run, scenarios in table.items()}


def shared_layouts(table: dict, scenarios: Sequence[str]) -> list[tuple]:
    """Layouts every run flew in every one of ``scenarios``, sorted."""
    sets = [set(table[run][s]) for run in table for s in scenarios if s in table[run]]
    if not sets or any(s not in table[run] for run in table for s in scenarios):
        return []
    return sorted(set.intersection(*sets))


def rate_matrix(table: dict, runs: Sequence[Run], scenario: str, layouts: Sequence[tuple]) -> np.ndarray:
    """[runs, layouts]: SR of each run on each layout."""
    return np.array([[np.mean(table[run][scenario][layout]) for layout in layouts] for run in runs])


def flip_matrix(table: dict, runs: Sequence[Run], layouts: Sequence[tuple], a: str = SEEN, b: str = UNSEEN) -> np.ndarray:
    """[runs, layouts]: share of the layout's UAVs whose success differs between scenarios ``a`` and ``b``."""
    return np.array([[np.mean(np.array(table[run][a][layout]) != np.array(table[run][b][layout]))
                      for layout in layouts] for run in runs])


# ---------------------------------------------------------------- an arm's runs laid out by seeds


def _seed_order(seed: int | None) -> int:
    return -1 if seed is None else seed


@dataclass
class Arm:
    """One policy label's success on shared layouts, laid out by seeds: ``rates[scenario]`` is
    [pretrain seeds, finetune seeds, layouts], NaN where the design has no run (a run that diverged)."""

    label: str
    pretrain_seeds: tuple
    finetune_seeds: tuple
    present: np.ndarray  # [pretrain seeds, finetune seeds] bool
    rates: dict[str, np.ndarray]
    flips: np.ndarray

    @property
    def runs(self) -> list[Run]:
        return [Run(self.label, p, f) for i, p in enumerate(self.pretrain_seeds)
                for j, f in enumerate(self.finetune_seeds) if self.present[i, j]]

    def per_run(self, values: np.ndarray) -> np.ndarray:
        """Layout means of ``values`` [pretrain, finetune, layouts], one per run in ``runs`` order."""
        return values.mean(axis=2)[self.present]


def arm_rates(table: dict, label: str, scenarios: Sequence[str], layouts: Sequence[tuple]) -> Arm:
    """``success_table``'s runs as an ``Arm`` on ``layouts`` (which every run flew in every one of ``scenarios``)."""
    pretrain = tuple(sorted({run.pretrain_seed for run in table}, key=_seed_order))
    finetune = tuple(sorted({run.finetune_seed for run in table}))
    present = np.zeros((len(pretrain), len(finetune)), dtype=bool)
    rates = {s: np.full((len(pretrain), len(finetune), len(layouts)), np.nan) for s in scenarios}
    flips = np.full((len(pretrain), len(finetune), len(layouts)), np.nan)
    for run in table:
        i, j = pretrain.index(run.pretrain_seed), finetune.index(run.finetune_seed)
        present[i, j] = True
        for s in scenarios:
            rates[s][i, j] = rate_matrix(table, [run], s, layouts)[0]
        flips[i, j] = flip_matrix(table, [run], layouts)[0]
    return Arm(label, pretrain, finetune, present, rates, flips)


def flat_arm(values: np.ndarray, label: str = "values") -> Arm:
    """[runs, layouts] as an arm of runs without pretrain seeds (each row one finetune seed)."""
    values = np.asarray(values, dtype=float)
    return Arm(label, (None,), tuple(range(values.shape[0])), np.ones((1, values.shape[0]), dtype=bool),
               {"values": values[None]}, np.full((1, *values.shape), np.nan))


Term = tuple[float, Arm, np.ndarray]
"""One part of an endpoint: coefficient, the arm, and its [pretrain, finetune, layouts] values."""


# ---------------------------------------------------------------- the bootstrap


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


def _same_runs(a: Arm, b: Arm) -> bool:
    return (a.pretrain_seeds, a.finetune_seeds) == (b.pretrain_seeds, b.finetune_seeds) and bool(
        np.array_equal(a.present, b.present))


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


# ---------------------------------------------------------------- where the variance is, and what designs buy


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


# ---------------------------------------------------------------- the study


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


def study(trials: Sequence[Mapping], runs: Mapping[str, Run], reference: str, treatment: str,
          confidence: float = 0.95, resamples: int = 2000, seed: int = 0) -> dict:
    """Per-run table, per-arm estimates, the main effect and the DiD of ``treatment`` against ``reference``
    (policy labels), their variance components, the validity anchors, the gates and the verdict, all on the
    layouts every run flew in the cube, unseen and no-obstacle scenes (and the sphere where every run flew it)."""
    trials = list(trials)
    tables = {label: success_table(trials, label, runs) for label in (reference, treatment)}
    if not all(tables.values()):
        return {"error": f"no trials of {reference!r} and {treatment!r} to compare"}
    scenarios = [SEEN, UNSEEN, CONTROL]
    if all(SEEN_CONTROL in scenes for table in tables.values() for scenes in table.values()):
        scenarios.append(SEEN_CONTROL)
    layouts = sorted(set.intersection(*[set(shared_layouts(t, scenarios)) for t in tables.values()]))
    if not layouts:
        return {"error": "no layouts shared by every run in the cube, unseen and no-obstacle scenes"}
    options = dict(confidence=confidence, resamples=resamples, seed=seed)
    arms = {label: arm_rates(table, label, scenarios, layouts) for label, table in tables.items()}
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
    validity = anchors(trials, runs, r, layouts, scenarios, options)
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


# ---------------------------------------------------------------- validity anchors


def anchor_labels(labels: Sequence[str]) -> dict[str, str | None]:
    """Which flown label is each anchor (None: not flown): the random-encoder arm, the seeker, the scripted."""
    main = [label for label in labels if not label.endswith("-last")]
    return {RANDOM_ARM: next((label for label in main if arm_method(label) == RANDOM_ARM), None),
            SEEKER: SEEKER if SEEKER in main else None, SCRIPTED: SCRIPTED if SCRIPTED in main else None}


def anchors(trials: Sequence[Mapping], runs: Mapping[str, Run], reference: Arm, layouts: Sequence[tuple],
            scenarios: Sequence[str], options: dict) -> dict:
    """The lower anchors (random encoder, seeker) and the upper one (scripted) on the study's layouts, each with
    SR cube, f_obs, SR(sphere) - SR(cube) and the flip rate, and the separation of SAC + RAE from the random
    encoder on cube. Which were not flown (or not on these layouts) is listed."""
    labels = anchor_labels(list(dict.fromkeys(trial["policy"] for trial in trials)))
    rows, missing = {}, []
    for name, label in labels.items():
        table = success_table(trials, label, runs) if label else {}
        if not table or set(layouts) - set(shared_layouts(table, scenarios)):
            missing.append(name)
            continue
        arm = arm_rates(table, label, scenarios, layouts)
        rows[name] = {"label": label, "arm": arm, **arm_statistics(arm, options)}
    separation = None
    if RANDOM_ARM in rows:
        random_arm = rows[RANDOM_ARM]["arm"]
        separation = endpoint(_arm_terms(reference, "sr_cube") + _arm_terms(random_arm, "sr_cube", -1.0),
                              **options).to_dict()
    return {"rows": {name: {k: v for k, v in row.items() if k != "arm"} for name, row in rows.items()},
            "missing": missing, "separation": separation,
            "discriminating": None if separation is None else bool(separation["value"] >= SEPARATION)}


# ---------------------------------------------------------------- gates and the decision rule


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
    if validity and validity.get("discriminating") is False:
        failed.append(f"the world is not discriminating: SAC + RAE beats the random encoder on cube by "
                      f"{100 * validity['separation']['value']:+.1f} pp, less than {100 * SEPARATION:.0f} pp")
    return failed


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
