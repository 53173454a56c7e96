"""``evaluate(cfg)``: fly every policy through every scenario of a suite on the same episodes.

The work is split into (scenario, evaluation seed) tasks, and with more than one worker each of
those by policy file, so that a suite of few scenarios still keeps every worker busy. A task
builds one env and flies its policies through the task's episodes, every episode reset from its
own seed, so a method's trials do not depend on which other methods, workers or task order there
were; trials.csv is written in (scenario, seed, policy) order whatever the split.

The stage's parts: ``planning`` (policies checked, tasks), ``flying`` (tasks flown), ``summaries`` (metrics) and
``trials_file`` (``trials.csv``); this module runs them and writes the evaluation folder.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from crl import learning_curves, seeds
from crl.checksums import sidecar
from crl.config import EvaluateConfig, to_dict, validate
from crl.errors import disk_full_is_user_error
from crl.evaluate import plots, tables
from crl.evaluate.flying import ordered_trials, run_tasks_on
from crl.evaluate.planning import PolicyEntry, Task, checked_policy, parse_policies, plan_tasks, trajectory_scenario
from crl.evaluate.suites import SCENES, SEED_RULE, SUITES, suite_scenarios
from crl.evaluate.summaries import summarise_suite
from crl.evaluate.trials_file import TRIALS_FILES, write_trials
from crl.files import atomic_path, atomic_write_text, claim_output_folder
from crl.jsonio import strict_dumps
from crl.locks import folder_lock, held_from_first_write
from crl.policy_source import make_policy
from crl.progress import StageProgress
from crl.provenance import versions
from crl.run_files import METRICS_JSON, TABLE_MD, TRAJECTORIES_NPZ, TRIALS_CSV
from crl.sim.env import MultiUAVEnv, check_sim
from crl.sim.preview import record_video


@dataclass
class EvaluateResult:
    out: Path
    suite: str
    labels: list[str]
    episodes: int
    trials: int
    seconds: float
    files: list[Path]
    metrics: dict

    def summary(self) -> str:
        lines = [f"{self.suite}: {self.trials} UAV trials ({self.episodes} episodes) in {self.seconds:.1f} s"]
        for scenario in self.metrics["scenarios"]:
            cells = [f"{label} {100 * scenario['results'][label]['success_rate']['mean']:.1f}%"
                     for label in self.labels]
            lines.append(f"  {scenario['name']}: success " + ", ".join(cells))
        short = tables.short_episode_note(self.metrics)
        if short:  # the smoke preset's 12-step episodes: a check that evaluate runs, not a measurement
            lines.append(f"note: {short}")
        return "\n".join(lines)


OUTPUT_FILES = (*TRIALS_FILES, TRAJECTORIES_NPZ, *(name for file in (METRICS_JSON, TABLE_MD)
                                                    for name in (file, sidecar(file).name)))


def evaluate(cfg: EvaluateConfig, show_progress: bool = True, overwrite: bool = False) -> EvaluateResult:
    """Evaluate into ``cfg.out`` holding its writer lock; a previous evaluation's outputs there are replaced.

    ``overwrite``: also write into a folder holding files crl did not write (never replacing them).
    """
    validate(cfg)
    SUITES.check(cfg.suite)
    SCENES.check(cfg.scene)
    check_sim(cfg.sim)
    with held_from_first_write(lambda: _claimed_evaluation_folder(cfg, overwrite)) as lock_out:
        return _evaluate(cfg, show_progress, lock_out)


@contextlib.contextmanager
def _claimed_evaluation_folder(cfg: EvaluateConfig, overwrite: bool):
    """The folder's writer lock, a full disk as one line, and a previous evaluation's files there gone."""
    with folder_lock(cfg.out, "evaluation folder"), disk_full_is_user_error(
            cfg.out,
            "an evaluation writes its files at its end, so none is complete: free some space and run it again"):
        claim_output_folder(cfg.out, "evaluation", OUTPUT_FILES + FIGURES, overwrite,
                            earlier_evaluation(Path(cfg.out))).clear()
        yield


FIGURES = (plots.TRAJECTORIES_PNG, plots.DISTANCE_SPEED_PNG, plots.SCALABILITY_PNG, plots.LEARNING_CURVES_PNG)


def earlier_evaluation(out: Path) -> list[str]:
    """The files of an evaluation written before output markers: its metrics.json holds crl's seed rule and
    versions. A metrics.json of anyone else names nothing crl may delete."""
    try:
        document = json.loads((out / METRICS_JSON).read_text())
        if "seed_rule" not in document or "crl" not in document["versions"]:
            return []
        return [*OUTPUT_FILES, *FIGURES, *(Path(name).name for name in document.get("figures", []))]
    except (OSError, ValueError, AttributeError, TypeError, KeyError):
        return []


def _evaluate(cfg: EvaluateConfig, show_progress: bool, lock_out) -> EvaluateResult:
    entries = parse_policies(cfg.policies)
    labels = list(dict.fromkeys(e.label for e in entries))
    entries = [checked_policy(entry, cfg.sim) for entry in entries]
    if cfg.plots and cfg.learning_curves:
        learning_curves.read_logs(cfg.learning_curves)  # a bad log fails now, not after the evaluation
    scenarios = suite_scenarios(cfg.suite, cfg.uav_counts, cfg.obstacle_counts, cfg.scene)
    tasks = plan_tasks(cfg, entries, by_policy=cfg.workers > 1)
    out = Path(cfg.out)
    lock_out()  # everything above only read; a previous evaluation's files are gone from here on
    total = sum(len(task.policies) for task in tasks) * cfg.episodes

    start = time.perf_counter()
    with EpisodeProgress(total, f"evaluate {cfg.suite}", show_progress) as advance:
        results = run_tasks_on(tasks, cfg.workers, advance)
    seconds = time.perf_counter() - start
    trials = ordered_trials(tasks, results, entries)
    flown = {label: traj for r in results for label, traj in r.trajectories.items()}
    trajectories = {label: flown[label] for label in labels if label in flown}

    summary = summarise_suite(trials, scenarios, labels, cfg)
    document = {
        "suite": cfg.suite, "policies": [dataclasses.asdict(e) for e in entries], "labels": labels,
        "episodes_per_seed": cfg.episodes, "seeds": cfg.seeds, "seed_rule": SEED_RULE,
        "seed_streams": seeds.record(["test"], cfg.seed),
        "trajectory_scenario": scenarios[trajectory_scenario(scenarios)].name,
        "seconds": seconds, "versions": versions(), "config": to_dict(cfg), **summary,
    }
    files = [write_trials(trials, out / TRIALS_CSV, out)]
    if trajectories:
        with atomic_path(out / TRAJECTORIES_NPZ, suffix=".npz") as temporary:
            np.savez_compressed(temporary, **{f"{label}/{k}": v for label, traj in trajectories.items()
                                              for k, v in traj.items()})
        files.append(out / TRAJECTORIES_NPZ)
    figures = []
    if cfg.plots:
        figures += plots.suite_plots(document, trajectories, out)
        if cfg.learning_curves:
            figures.append(plots.plot_learning_curves(cfg.learning_curves, out / plots.LEARNING_CURVES_PNG))
    document["figures"] = [f.name for f in figures]
    # checksummed: a study's report and its rerun trust these as they trust trials.csv
    atomic_write_text(out / METRICS_JSON, strict_dumps(_plain(document), indent=1), checksum=True)
    atomic_write_text(out / TABLE_MD, tables.suite_markdown(document), checksum=True)
    files += figures + [out / METRICS_JSON, out / TABLE_MD]
    if cfg.video:
        files.append(write_video(cfg, entries[0], tasks[0]))
    return EvaluateResult(out, cfg.suite, labels, total, len(trials), seconds,
                          files, document)


def write_video(cfg: EvaluateConfig, entry: PolicyEntry, task: Task) -> Path:
    """The depth views and top-down map of the first policy's first episode in the first scenario."""
    reset_seed, policy_seed = task.episodes[0]
    with MultiUAVEnv(task.sim) as env:
        return record_video(env, make_policy(entry.source, task.sim, policy_seed), Path(cfg.video), seed=reset_seed)


def _plain(value):
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return value.item()
    return value


class EpisodeProgress(StageProgress):
    """Episodes flown (or nothing), yielding ``advance(n)``."""

    def __init__(self, total: int, description: str, show: bool):
        super().__init__(description, total, 0, show)

    def __enter__(self) -> Callable[[int], None]:
        super().__enter__()
        return self.advance
