"""Statistics that count training runs: the study's endpoints with two-level bootstrap intervals.

A method's success on a scene varies far more between training runs (~7-25 pp) than between test
episodes of one run (~2 pp), so an interval over episodes of one network says that two networks
differ, not two methods. Here every endpoint is computed per run on layouts shared by every
scenario and every run, and the interval resamples at both levels: runs within an arm (paired
across arms by run key, pretrain seed x finetune seed, which carries the same finetune seed), then
layouts within each run (paired across the run's scenarios and across the arms of a pair).

- per run and layout: SR(scenario) = share of the layout's UAVs that arrived;
- shape gap = SR(unseen) - SR(cube); f_obs = SR(no obstacles) - SR(cube): how much of the outcome
  obstacles decide at all, which bounds any shape effect;
- flip rate: share of (layout, UAV) trials whose success differs between cube and unseen;
- DiD = gap(CRL) - gap(RAE) (the primary endpoint: does CRL lose less to unseen shapes?), and the
  main effect SR_CRL(unseen) - SR_RAE(unseen) (the paper's table 5 claim).

Everything here is a pure function of trial records (``crl evaluate``'s ``trials.csv``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from crl.evaluate.metrics import percentile_interval

STUDY_SUITE = "generalisation"
"""The suite the study's question is answered on (``crl.evaluate.suites``)."""
SEEN, UNSEEN, CONTROL = "cube", "mixed", "no-obstacles"
DECISION_MARGIN = 0.03
"""A DiD below +3 pp is no useful shape-specific benefit at this scale (STUDY.md: detectable ~3.5-4 pp)."""
DECISION_RULE = (
    "Primary endpoint: DiD = [SR_CRL(unseen) - SR_CRL(cube)] - [SR_RAE(unseen) - SR_RAE(cube)], per run pair on "
    "shared layouts, with a 95% two-level bootstrap interval (runs, then layouts within runs). "
    "If the interval lies wholly below +3 pp: no useful shape-specific benefit of CRL at this scale. "
    "If it lies wholly above 0: CRL generalises better to unseen shapes than RAE. "
    "Otherwise: inconclusive at this scale. "
    "Secondary endpoint: the main effect SR_CRL(unseen) - SR_RAE(unseen), same interval; it supports the paper's "
    "claim only if its interval lies wholly above 0, refutes it if wholly below 0. "
    "Read both against f_obs = SR(no obstacles) - SR(cube): where obstacles decide few outcomes, no shape effect "
    "larger than f_obs can exist, and a small DiD says little about shapes.")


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


def success_table(trials: Sequence[Mapping], policy: str, runs: Mapping[str, Run]) -> dict:
    """{run: {scenario: {layout: [success per UAV, in agent order]}}} for one policy label."""
    table: dict = {}
    for trial in trials:
        if trial["policy"] != policy:
            continue
        run = runs[run_folder(trial["checkpoint"])]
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


# ---------------------------------------------------------------- the bootstrap


def two_level_samples(values: np.ndarray, resamples: int, rng: np.random.Generator) -> np.ndarray:
    """Bootstrap means of ``values`` [runs, layouts]: draw runs with replacement, then for each drawn run its
    layouts with replacement; the statistic is the mean over drawn runs of their layout means."""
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


@dataclass
class Estimate:
    value: float
    low: float
    high: float
    runs: int
    layouts: int
    one_level_low: float
    one_level_high: float

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def estimate(values: np.ndarray, confidence: float = 0.95, resamples: int = 2000, seed: int = 0) -> Estimate:
    """Mean of ``values`` [runs, layouts] with its two-level interval (and the one-level one beside it)."""
    values = np.asarray(values, dtype=float)
    rng = np.random.default_rng(seed)
    low, high = percentile_interval(two_level_samples(values, resamples, rng), confidence)
    one_low, one_high = percentile_interval(one_level_samples(values, resamples, rng), confidence)
    return Estimate(float(values.mean()), low, high, values.shape[0], values.shape[1], one_low, one_high)


def difference_estimate(a: np.ndarray, b: np.ndarray, paired: bool, confidence: float = 0.95,
                        resamples: int = 2000, seed: int = 0) -> Estimate:
    """mean(a) - mean(b) of two arms' [runs, layouts] matrices. Paired (rows are run pairs sharing their key):
    the two-level bootstrap of the row-wise difference; unpaired: each arm resampled on its own."""
    if paired:
        return estimate(np.asarray(a) - np.asarray(b), confidence, resamples, seed)
    rng = np.random.default_rng(seed)
    samples = two_level_samples(a, resamples, rng) - two_level_samples(b, resamples, rng)
    one = one_level_samples(a, resamples, rng) - one_level_samples(b, resamples, rng)
    low, high = percentile_interval(samples, confidence)
    one_low, one_high = percentile_interval(one, confidence)
    return Estimate(float(np.mean(a) - np.mean(b)), low, high, min(len(a), len(b)), np.shape(a)[1], one_low, one_high)


# ---------------------------------------------------------------- the study


def study(trials: Sequence[Mapping], runs: Mapping[str, Run], reference: str, treatment: str,
          confidence: float = 0.95, resamples: int = 2000, seed: int = 0) -> dict:
    """Per-run table, per-arm f_obs and flip rate, the DiD and the main effect of ``treatment`` against
    ``reference`` (policy labels), all on the layouts every run flew in cube, unseen and no-obstacle scenes."""
    tables = {label: success_table(trials, label, runs) for label in (reference, treatment)}
    if not all(tables.values()):
        return {"error": f"no trials of {reference!r} and {treatment!r} to compare"}
    layouts = sorted(set.intersection(*[set(shared_layouts(t, (SEEN, UNSEEN, CONTROL))) for t in tables.values()]))
    if not layouts:
        return {"error": "no layouts shared by every run in the cube, unseen and no-obstacle scenes"}
    options = dict(confidence=confidence, resamples=resamples, seed=seed)
    arms, per_run, matrices = {}, [], {}
    for label, table in tables.items():
        order = sorted(table, key=lambda r: (r.pretrain_seed if r.pretrain_seed is not None else -1, r.finetune_seed))
        seen, unseen, control = (rate_matrix(table, order, s, layouts) for s in (SEEN, UNSEEN, CONTROL))
        flips = flip_matrix(table, order, layouts)
        matrices[label] = {"runs": order, "seen": seen, "unseen": unseen, "gap": unseen - seen}
        arms[label] = {"runs": len(order), "sr_cube": estimate(seen, **options).to_dict(),
                       "sr_unseen": estimate(unseen, **options).to_dict(),
                       "sr_no_obstacles": estimate(control, **options).to_dict(),
                       "shape_gap": estimate(unseen - seen, **options).to_dict(),
                       "f_obs": estimate(control - seen, **options).to_dict(),
                       "flip_rate": estimate(flips, **options).to_dict()}
        for i, run in enumerate(order):
            per_run.append({"arm": label, "pretrain_seed": run.pretrain_seed, "finetune_seed": run.finetune_seed,
                            "sr_cube": float(seen[i].mean()), "sr_unseen": float(unseen[i].mean()),
                            "sr_no_obstacles": float(control[i].mean()), "shape_gap": float((unseen - seen)[i].mean()),
                            "f_obs": float((control - seen)[i].mean()), "flip_rate": float(flips[i].mean())})
    a, b = matrices[treatment], matrices[reference]
    keys_a, keys_b = [r.key for r in a["runs"]], [r.key for r in b["runs"]]
    paired = keys_a == keys_b
    if not paired:  # pair what can be paired: the keys both arms have
        common = [k for k in keys_a if k in set(keys_b)]
        if len(common) >= 2:
            paired = True
            pick_a = [keys_a.index(k) for k in common]
            pick_b = [keys_b.index(k) for k in common]
            a = {name: (m[pick_a] if name != "runs" else [a["runs"][i] for i in pick_a]) for name, m in a.items()}
            b = {name: (m[pick_b] if name != "runs" else [b["runs"][i] for i in pick_b]) for name, m in b.items()}
    did = difference_estimate(a["gap"], b["gap"], paired, **options)
    main = difference_estimate(a["unseen"], b["unseen"], paired, **options)
    seen_effect = difference_estimate(a["seen"], b["seen"], paired, **options)
    return {"reference": reference, "treatment": treatment, "layouts": len(layouts), "paired": paired,
            "confidence": confidence, "arms": arms, "per_run": per_run, "did": did.to_dict(),
            "main_effect": main.to_dict(), "seen_effect": seen_effect.to_dict(),
            "verdict": verdict(did, main, [arms[label]["f_obs"]["value"] for label in arms])}


def verdict(did: Estimate, main: Estimate, f_obs: Sequence[float]) -> dict:
    """The pre-stated decision rule (``DECISION_RULE``) applied to the two endpoints."""
    margin = DECISION_MARGIN
    if did.high < margin:
        primary = (f"no useful shape-specific benefit of CRL at this scale: the DiD interval lies below "
                   f"+{100 * margin:.0f} pp")
        if did.high < 0:
            primary += " (and below 0: CRL loses more than RAE to unseen shapes)"
    elif did.low > 0:
        primary = "CRL generalises better to unseen shapes than RAE: the DiD interval lies above 0"
    else:
        primary = (f"inconclusive at this scale: the DiD interval reaches both 0 and +{100 * margin:.0f} pp")
    if main.low > 0:
        secondary = "CRL beats RAE on unseen shapes (the main-effect interval lies above 0)"
    elif main.high < 0:
        secondary = "CRL does worse than RAE on unseen shapes (the main-effect interval lies below 0)"
    else:
        secondary = "the main-effect interval contains 0: this scale cannot tell CRL from RAE on unseen shapes"
    caveat = ""
    smallest = min(f_obs) if f_obs else float("nan")
    if np.isfinite(smallest) and smallest < margin:
        caveat = (f"obstacles decide only {100 * smallest:.1f} pp of the outcomes for at least one arm (f_obs), "
                  f"less than the +{100 * margin:.0f} pp margin: the scene leaves little for shapes to decide")
    return {"primary": primary, "secondary": secondary, "caveat": caveat}
