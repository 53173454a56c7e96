"""Trial records as training runs: each run's success per scenario and layout, and an arm's runs laid out by
pretrain and finetune seeds (``Arm``), what every between-run statistic reads."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from crl.run_identity import Run

STUDY_SUITE = "generalisation"
"""The suite the study's question is answered on (``crl.evaluate.suites``)."""
SEEN, UNSEEN, CONTROL, SEEN_CONTROL = "cube", "mixed", "no-obstacles", "sphere"


def layout_key(trial: Mapping) -> tuple:
    return (int(trial["eval_seed"]), int(trial["episode"]))


def _success(trial: Mapping) -> float:
    value = trial["success"]
    return float(value if not isinstance(value, str) else value == "True")


def success_table(trials: Sequence[Mapping], policy: str) -> dict:
    """{run: {scenario: {layout: [success per UAV, in agent order]}}} for one policy label, each trial's run read
    from its identity columns (``crl.run_identity``)."""
    table: dict = {}
    files: dict[Run, str] = {}
    for trial in trials:
        if trial["policy"] != policy:
            continue
        run = Run.of(trial)
        if files.setdefault(run, str(trial["checkpoint"])) != str(trial["checkpoint"]):
            raise ValueError(f"policies {files[run]!r} and {trial['checkpoint']!r} of {policy!r} name the same run "
                             f"{run.name!r}; give each its own seeds")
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


def flip_matrix(table: dict, runs: Sequence[Run], layouts: Sequence[tuple],
                a: str = SEEN, b: str = UNSEEN) -> np.ndarray:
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


def _same_runs(a: Arm, b: Arm) -> bool:
    return (a.pretrain_seeds, a.finetune_seeds) == (b.pretrain_seeds, b.finetune_seeds) and bool(
        np.array_equal(a.present, b.present))
