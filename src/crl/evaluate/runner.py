"""``evaluate(cfg)``: fly every policy through every scenario of a suite on the same episodes.

The work is split into (scenario, evaluation seed) tasks, and with more than one worker each of
those by policy file, so that a suite of few scenarios still keeps every worker busy. A task
builds one env and flies its policies through the task's episodes, every episode reset from its
own seed, so a method's trials do not depend on which other methods, workers or task order there
were; trials.csv is written in (scenario, seed, policy) order whatever the split.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from crl import seeds
from crl.config import EvaluateConfig, SimConfig, from_dict, to_dict, validate
from crl.config.worlds import world_id, world_name
from crl.errors import UserError, disk_full_is_user_error
from crl import learning_curves
from crl.evaluate import metrics, plots, tables
from crl.evaluate.suites import SCENES, SEED_RULE, SUITES, Scenario, episode_seeds, suite_scenarios
from crl.files import atomic_path, atomic_write_text, claim_output_folder
from crl.finetune.policy_file import read_policy_file
from crl.finetune.selection import SELECTIONS, resolve_policy_source
from crl.integrations import SB3_PREFIX
from crl.jsonio import strict_dumps
from crl.nets import EncoderSpec
from crl.locks import folder_lock
from crl.pool import run_tasks
from crl.policy_source import BUILT_IN, make_policy
from crl.progress import StageProgress
from crl.provenance import versions
from crl.run_files import METRICS_JSON, TABLE_MD, TRAJECTORIES_NPZ, TRIALS_CSV
from crl.sim.env import MultiUAVEnv, check_sim
from crl.sim.preview import record_video

TRIAL_FIELDS = ("suite", "scenario", "seen", "policy", "checkpoint", "checkpoint_index", "eval_seed", "episode",
                "reset_seed", "agent", "outcome", "success", "crashed", "path_length", "flight_time",
                "start_goal_distance", "num_uavs", "num_obstacles", "shape", "weather", "world", "world_id", "transfer")
"""``checkpoint`` is relative to the evaluation folder (a moved study folder keeps its report); ``world`` and
``world_id`` name the world flown (``crl.config.worlds``), ``transfer`` marks a policy flown outside the world it
was trained in."""


@dataclass(frozen=True)
class PolicyEntry:
    """One policy to evaluate: ``label`` names the method, ``index`` its training seed among its label."""

    label: str
    source: str
    index: int = 0
    world_id: str = ""
    """The world the policy was trained in; empty for built-in and SB3 policies, which fly any world as it is."""


def parse_policies(specs: list[str]) -> list[PolicyEntry]:
    """``scripted``, ``random``, ``PATH``, ``sb3:PATH`` or ``LABEL=`` one of those; a PATH alone is labelled
    by its run folder. PATH may be a finetune run folder with ``:best`` or ``:last`` (``crl.finetune.selection``):
    the kept policy that rule selects, labelled ``RUN:best`` unless a label is given."""
    entries, counts = [], {}
    for spec in specs:
        label, _, source = spec.rpartition("=") if "=" in spec else ("", "", spec)
        source = source.strip()
        if not label:
            label = source if source in BUILT_IN else _label_for_path(Path(source.removeprefix(SB3_PREFIX)))
        label = label.strip()
        source = resolve_policy_source(source)
        if not label or not source:
            raise UserError(f"policy {spec!r} is not valid; give {', '.join(BUILT_IN)}, PATH, sb3:PATH or LABEL=PATH")
        entries.append(PolicyEntry(label, source, counts.get(label, 0)))
        counts[label] = counts.get(label, 0) + 1
    return entries


def _label_for_path(path: Path) -> str:
    # runs/repro/finetune/crl/policy.pt -> "crl": the run folder names the method better than the file.
    run, _, rule = str(path).rpartition(":")
    if rule in SELECTIONS and run:
        return f"{Path(run).name}:{rule}"
    return path.parent.name if path.parent.name not in ("", ".") else path.stem


def checked_policy(entry: PolicyEntry, sim: SimConfig) -> PolicyEntry:
    """``entry`` with the world its checkpoint was trained in (a file from before worlds: its stored sim's), after
    failing before any episode if the checkpoint is missing or was trained for other observations."""
    if entry.source in BUILT_IN:
        return entry
    if entry.source.startswith(SB3_PREFIX):
        make_policy(entry.source, sim, 0)  # loads the model and checks its observation space
        return entry
    if not Path(entry.source).is_file():
        raise UserError(
            f"policy checkpoint {entry.source!r} does not exist; pass {', '.join(BUILT_IN)} or the policy file "
            "that `crl finetune` wrote")
    payload = read_policy_file(entry.source)
    trained = EncoderSpec.from_dict(payload["spec"])
    rendered = EncoderSpec.from_sim(sim, feature_dim=trained.feature_dim)
    differs = trained.input_mismatches(rendered)
    if differs:
        raise UserError(
            f"policy {entry.source!r} was trained on {trained.describe()} but this evaluation renders "
            f"{rendered.describe()} (differs in {', '.join(differs)}); evaluate at the preset it was trained with "
            + (f"or pass --set sim.image_size={trained.image_size}" if "image_size" in differs else "or with its sim settings"))
    make_policy(entry.source, sim, 0)  # the whole file loads
    return dataclasses.replace(entry, world_id=world_id(from_dict(SimConfig, payload["sim"])))


@dataclass(frozen=True)
class Task:
    scenario: Scenario
    sim: SimConfig
    eval_seed: int
    episodes: list[tuple[int, int]]
    policies: list[PolicyEntry]
    record_trajectory: bool


@dataclass
class TaskResult:
    trials: list[dict]
    trajectories: dict[str, dict[str, np.ndarray]]
    """Per policy label: ``positions`` [T, N, 3], ``flying`` [T, N] and the scene of the recorded episode."""


def fly_episode(env: MultiUAVEnv, policy, reset_seed: int, record: bool = False):
    """Run one episode to its end; the trial records and, with ``record``, the flown positions."""
    obs = env.reset(seed=reset_seed)
    positions, flying = [env.state.position.copy()], [env.active.copy()]
    while env.active.any():
        was_active = env.active.copy()
        obs, *_ = env.step(policy.act(obs))
        if record:
            positions.append(env.state.position.copy())
            flying.append(was_active)  # the step that ended a flight still belongs to it
    trajectory = None
    if record:
        scene = env.scene
        trajectory = {"positions": np.array(positions), "flying": np.array(flying), "starts": scene.starts,
                      "goals": scene.goals, "obstacle_positions": scene.obstacle_positions,
                      "obstacle_shapes": np.array(scene.obstacle_shapes, dtype=str),
                      "obstacle_sizes": np.array([shape.size for shape, _, _ in scene.obstacles(env.config)])}
    return env.records(), trajectory


def run_task(task: Task, on_episode: Callable[[int], None] | None = None) -> TaskResult:
    cfg, scenario = task.sim, task.scenario
    trials, trajectories = [], {}
    world = {"world": world_name(cfg), "world_id": world_id(cfg)}
    flown: dict[str, list[list[dict]]] = {}  # a file listed twice (best = last) flies once: the same episodes
    with MultiUAVEnv(cfg) as env:
        for entry in task.policies:
            loaded = None if entry.source in BUILT_IN else make_policy(entry.source, cfg, task.episodes[0][1])
            for k, (reset_seed, policy_seed) in enumerate(task.episodes):
                if loaded is None:
                    policy = make_policy(entry.source, cfg, policy_seed)  # a fresh, episode-seeded policy
                else:
                    policy = loaded
                    if hasattr(policy, "reset"):
                        policy.reset(policy_seed)
                record = task.record_trajectory and k == 0 and entry.index == 0
                cache = None if loaded is None else flown.setdefault(entry.source, [])
                if cache is not None and k < len(cache) and not record:
                    records, trajectory = cache[k], None
                else:
                    records, trajectory = fly_episode(env, policy, reset_seed, record)
                    if cache is not None and k == len(cache):
                        cache.append(records)
                if trajectory is not None:
                    trajectories[entry.label] = trajectory
                for r in records:
                    trials.append({
                        "suite": scenario.suite, "scenario": scenario.name, "seen": scenario.seen,
                        "policy": entry.label, "checkpoint": entry.source, "checkpoint_index": entry.index,
                        "eval_seed": task.eval_seed, "episode": k, "reset_seed": reset_seed, "agent": r["agent"],
                        "outcome": r["outcome"], "success": r["outcome"] == "arrived", "crashed": r["crashed"],
                        "path_length": r["path_length"], "flight_time": r["flight_time"],
                        "start_goal_distance": r["start_goal_distance"], "num_uavs": cfg.num_uavs,
                        "num_obstacles": cfg.num_obstacles, "shape": cfg.shape, "weather": cfg.weather,
                        **world, "transfer": bool(entry.world_id) and entry.world_id != world["world_id"],
                    })
                if on_episode is not None:
                    on_episode(1)
    return TaskResult(trials, trajectories)


def source_groups(entries: list[PolicyEntry]) -> list[list[PolicyEntry]]:
    """Entries that name one file stay in one task, which flies it once (a best policy that is also the last)."""
    groups: dict[str, list[PolicyEntry]] = {}
    for entry in entries:
        groups.setdefault(entry.source, []).append(entry)
    return list(groups.values())


def plan_tasks(cfg: EvaluateConfig, entries: list[PolicyEntry], by_policy: bool = False) -> list[Task]:
    """One task per (scenario, seed); with ``by_policy``, one per (scenario, seed, policy file)."""
    scenarios = suite_scenarios(cfg.suite, cfg.uav_counts, cfg.obstacle_counts, cfg.scene)
    groups = source_groups(entries) if by_policy else [entries]
    tasks = []
    for s, scenario in enumerate(scenarios):
        sim = scenario.config(cfg.sim)
        for j in range(cfg.seeds):
            for group in groups:
                tasks.append(Task(scenario, sim, j, episode_seeds(cfg.seed, j, cfg.episodes), group,
                                  record_trajectory=(s == trajectory_scenario(scenarios) and j == 0)))
    return tasks


def ordered_trials(tasks: list[Task], results: list[TaskResult], entries: list[PolicyEntry]) -> list[dict]:
    """Trials in (scenario, seed, policy) order, however the policies were split into tasks."""
    position = {(e.label, e.index): i for i, e in enumerate(entries)}
    cells: dict[tuple[str, int], int] = {}
    keyed = []
    for task, result in zip(tasks, results):
        cell = cells.setdefault((task.scenario.name, task.eval_seed), len(cells))
        keyed += [((cell, position[(t["policy"], t["checkpoint_index"])]), t) for t in result.trials]
    return [trial for _, trial in sorted(keyed, key=lambda item: item[0])]


def trajectory_scenario(scenarios: list[Scenario]) -> int:
    """Figure 8 shows an unseen scene: the first unseen scenario of the suite, else the first."""
    return next((i for i, s in enumerate(scenarios) if s.seen is False), 0)


def run_tasks_on(tasks: list[Task], workers: int, on_episode: Callable[[int], None]) -> list[TaskResult]:
    """Results in task order, from this process (one worker) or ``workers`` spawned processes.

    Trained policies act on one torch thread in the workers (``crl.nets.torch_threads``).
    """
    return run_tasks(run_task, tasks, workers, on_episode)


# ---------------------------------------------------------------- summaries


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


# ---------------------------------------------------------------- the stage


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
        return "\n".join(lines)


OUTPUT_FILES = (TRIALS_CSV, TRAJECTORIES_NPZ, METRICS_JSON, TABLE_MD)


def evaluate(cfg: EvaluateConfig, show_progress: bool = True, overwrite: bool = False) -> EvaluateResult:
    """Evaluate into ``cfg.out`` holding its writer lock; a previous evaluation's outputs there are replaced.

    ``overwrite``: also write into a folder holding files crl did not write (never replacing them).
    """
    validate(cfg)
    SUITES.check(cfg.suite)
    SCENES.check(cfg.scene)
    check_sim(cfg.sim)
    with contextlib.ExitStack() as held:  # the folder's writer lock, from the first write on
        def lock_out() -> None:
            held.enter_context(folder_lock(cfg.out, "evaluation folder"))
            held.enter_context(disk_full_is_user_error(cfg.out, "an evaluation writes its files at its end, so none "
                                                                "is complete: free some space and run it again"))
            claim_output_folder(cfg.out, "evaluation", OUTPUT_FILES + FIGURES, overwrite,
                                earlier_evaluation(Path(cfg.out))).clear()

        return _evaluate(cfg, show_progress, lock_out)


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
    atomic_write_text(out / METRICS_JSON, strict_dumps(_plain(document), indent=1))
    atomic_write_text(out / TABLE_MD, tables.suite_markdown(document))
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


def write_trials(trials: list[dict], path: Path, folder: Path | None = None) -> Path:
    """``trials`` as CSV; with ``folder``, checkpoint paths relative to it (built-in policy names stay as they are)."""
    def relative(source: str) -> str:
        if folder is None or source in BUILT_IN or source.startswith(SB3_PREFIX):
            return source
        return os.path.relpath(Path(source).resolve(), Path(folder).resolve())

    with atomic_path(path) as temporary, temporary.open("w", newline="") as f:
        writer = csv.DictWriter(f, TRIAL_FIELDS)
        writer.writeheader()
        writer.writerows({**t, "checkpoint": relative(t["checkpoint"])} for t in trials)
    return path


def read_trials(path: str | Path) -> list[dict]:
    """Trial records back from ``trials.csv`` with their numeric and boolean fields typed."""
    floats = ("path_length", "flight_time", "start_goal_distance")
    ints = ("checkpoint_index", "eval_seed", "episode", "reset_seed", "agent", "num_uavs", "num_obstacles")
    rows = []
    with Path(path).open(newline="") as f:
        for row in csv.DictReader(f):
            for k in floats:
                row[k] = float(row[k])
            for k in ints:
                row[k] = int(row[k])
            for k in ("success", "crashed", "transfer"):
                row[k] = row.get(k) == "True"  # trials.csv from before worlds has no transfer column
            row["seen"] = {"True": True, "False": False}.get(row["seen"])
            rows.append(row)
    return rows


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
