"""Tasks flown: one env per task, every episode reset from its own seed, trial records in (scenario, seed, policy)
order however the policies were split into tasks."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from crl.config.worlds import world_id, world_name
from crl.evaluate.planning import PolicyEntry, Task
from crl.policy_source import BUILT_IN, make_policy
from crl.pool import run_tasks
from crl.sim.builtin_policies import bind_world
from crl.sim.env import MultiUAVEnv


@dataclass
class TaskResult:
    trials: list[dict]
    trajectories: dict[str, dict[str, np.ndarray]]
    """Per policy label: ``positions`` [T, N, 3], ``flying`` [T, N] and the scene of the recorded episode."""


def fly_episode(env: MultiUAVEnv, policy, reset_seed: int, record: bool = False):
    """Run one episode to its end; the trial records and, with ``record``, the flown positions."""
    obs = env.reset(seed=reset_seed)
    bind_world(policy, env)
    positions, flying = [env.state.position.copy()], [env.active.copy()]
    while env.active.any():
        was_active = env.active.copy()
        actions = policy.act(obs, flying=was_active) if getattr(policy, "acts_on_flying", False) else policy.act(obs)
        obs, *_ = env.step(actions)
        if record:
            positions.append(env.state.position.copy())
            flying.append(was_active)  # the step that ended a flight still belongs to it
    trajectory = None
    if record:
        scene = env.scene
        obstacles = scene.obstacles(env.config)  # (shape, centre, yaw) as the crash checks and the camera use them
        trajectory = {"positions": np.array(positions), "flying": np.array(flying), "starts": scene.starts,
                      "goals": scene.goals, "obstacle_positions": scene.obstacle_positions,
                      "obstacle_shapes": np.array(scene.obstacle_shapes, dtype=str),
                      "obstacle_sizes": np.array([shape.size for shape, _, _ in obstacles]),
                      "obstacle_yaws": np.array([yaw for _, _, yaw in obstacles])}
    return env.records(), trajectory


def run_task(task: Task, on_episode: Callable[[int], None] | None = None) -> TaskResult:
    cfg, scenario = task.sim, task.scenario
    trials, trajectories = [], {}
    world = {"world": world_name(cfg), "world_id": world_id(cfg)}
    flown: dict[str, list[list[dict]]] = {}  # a file listed twice (best = last) flies once: the same episodes
    with MultiUAVEnv(cfg) as env:
        for entry in task.policies:
            loaded = None if entry.source in BUILT_IN else make_policy(entry.source, cfg, task.episodes[0][1])
            identity = entry.identity.columns()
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
                        **identity,
                    })
                if on_episode is not None:
                    on_episode(1)
    return TaskResult(trials, trajectories)


def ordered_trials(tasks: list[Task], results: list[TaskResult], entries: list[PolicyEntry]) -> list[dict]:
    """Trials in (scenario, seed, policy) order, however the policies were split into tasks."""
    position = {(e.label, e.index): i for i, e in enumerate(entries)}
    cells: dict[tuple[str, int], int] = {}
    keyed = []
    for task, result in zip(tasks, results):
        cell = cells.setdefault((task.scenario.name, task.eval_seed), len(cells))
        keyed += [((cell, position[(t["policy"], t["checkpoint_index"])]), t) for t in result.trials]
    return [trial for _, trial in sorted(keyed, key=lambda item: item[0])]


def run_tasks_on(tasks: list[Task], workers: int, on_episode: Callable[[int], None]) -> list[TaskResult]:
    """Results in task order, from this process (one worker) or ``workers`` spawned processes.

    Trained policies act on one torch thread in the workers (``crl.nets.torch_threads``).
    """
    return run_tasks(run_task, tasks, workers, on_episode)
