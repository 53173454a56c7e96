"""The rollout worker: fly episodes, render every instant once per variant, write one shard.

A shard task is idempotent: if its shard is already complete on disk it is left alone, so
rerunning a collection, or Ray retrying a task, never duplicates or changes data.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from crl import seeds
from crl.collect.behaviour import behaviour_policy
from crl.config import CollectConfig, to_dict
from crl.data import schema
from crl.data.manifest import SHARDS_DIR, data_settings
from crl.data.shard import ShardWriter, read_attrs, sha256_of, shard_name
from crl.interrupt import raise_if_interrupted
from crl.jsonio import strict_dumps
from crl.sim.builtin_policies import bind_world


@dataclass(frozen=True)
class ShardTask:
    config: CollectConfig
    """The effective config (``sim.shape`` is the first variant)."""
    fingerprint: str
    folder: str
    index: int
    first_episode: int
    episodes: int

    @property
    def path(self) -> Path:
        return Path(self.folder) / SHARDS_DIR / shard_name(self.index)


@dataclass(frozen=True)
class ShardInfo:
    name: str
    first_episode: int
    episodes: int
    rows: int
    bytes: int
    sha256: str

    def manifest_entry(self) -> dict:
        return dict(self.__dict__)


def episode_seeds(seed: int, episode: int) -> tuple[int, int]:
    """(env reset seed, policy seed) of episode ``episode``: the ``collect`` stream of ``crl.seeds``."""
    return seeds.collect_episode(seed, episode)


def layout_for(config: CollectConfig) -> schema.Layout:
    sim = config.sim
    return schema.Layout(tuple(config.variants), sim.image_size, sim.num_uavs, sim.num_obstacles)


def finished_shard(task: ShardTask, entry: dict | None = None) -> ShardInfo | None:
    """The shard's info if a complete shard of this task is on disk (matching ``entry``, its manifest
    entry, when there is one), else None."""
    path = task.path
    if not path.is_file():
        return None
    try:
        attrs = read_attrs(path)
    except OSError:  # not even readable: a damaged file under the final name
        return None
    expected = {schema.ATTR_FORMAT: schema.FORMAT_NAME, schema.ATTR_VERSION: schema.FORMAT_VERSION,
                schema.ATTR_FINGERPRINT: task.fingerprint, schema.ATTR_FIRST_EPISODE: task.first_episode,
                schema.ATTR_EPISODE_COUNT: task.episodes}
    if any(attrs.get(key) != value for key, value in expected.items()):
        return None
    if entry is not None and entry.get("bytes") != path.stat().st_size:
        return None  # cheaper than hashing a file that can't match
    info = ShardInfo(path.name, task.first_episode, task.episodes, int(attrs[schema.ATTR_ROWS]),
                     path.stat().st_size, sha256_of(path))
    return info if entry is None or entry == info.manifest_entry() else None


def collect_shard(task: ShardTask, on_episode: Callable[[int], None] | None = None) -> ShardInfo:
    """Write the shard of ``task`` (unless complete already); ``on_episode(rows)`` after each episode."""
    finished = finished_shard(task)
    if finished is not None:
        return finished
    from crl.sim import MultiUAVEnv

    config = task.config
    policy_for = behaviour_policy(config.policy, config.sim)
    # Only the settings that decide the data: a shard's bytes don't depend on where or how it was made.
    attrs = {schema.ATTR_CONFIG: strict_dumps(data_settings(to_dict(config))),
             schema.ATTR_FINGERPRINT: task.fingerprint, schema.ATTR_FIRST_EPISODE: task.first_episode}
    with MultiUAVEnv(config.sim) as env, ShardWriter(task.path, layout_for(config),
                                                     config.compression, attrs) as writer:
        for episode in range(task.first_episode, task.first_episode + task.episodes):
            rows, entry, final = rollout_episode(env, policy_for, config.variants, episode, config.seed)
            writer.append_episode(rows, entry, final)
            if on_episode is not None:
                on_episode(len(rows["episode"]))
    return ShardInfo(task.path.name, task.first_episode, task.episodes, writer.rows,
                     task.path.stat().st_size, sha256_of(task.path))


def rollout_episode(env, policy_for, variants: list[str], episode: int, seed: int) -> tuple[dict, dict, dict]:
    """Fly one episode; rows ordered by (agent, step), the episode's table entry and each UAV's
    final observation (agent order).

    A row is one UAV at one instant while it is in the episode: what it saw (every variant),
    where it was, what it did and what followed. Its last row is the step it arrived, crashed
    or ran out of time on; what it saw after that step is its final observation.
    """
    reset_seed, policy_seed = episode_seeds(seed, episode)
    obs = env.reset(seed=reset_seed)
    policy = policy_for(policy_seed)
    bind_world(policy, env)
    steps: list[dict[str, np.ndarray]] = []
    finals: dict[int, dict[str, np.ndarray]] = {}
    frames = env.render_variants(variants)  # [V, N, H, W] of this instant
    while env.active.any():
        flying = env.active.copy()
        pose = env.pose()
        actions = np.asarray(policy.act(obs), dtype=np.float32)
        next_obs, reward, terminated, truncated, info = env.step(actions)
        agents = np.flatnonzero(flying)
        depth = schema.depth_to_millimetres(frames[:, agents].transpose(1, 0, 2, 3))
        steps.append({
            "agent": agents, "step": np.full(len(agents), env.step_count - 1),
            "depth": depth, "d_min": frame_minimum(depth),
            "pose": pose[agents], "velocity": obs["velocity"][agents], "goal": obs["goal"][agents],
            "action": actions[agents], "reward": reward[agents],
            "terminal": terminated[agents], "truncated": truncated[agents],
        })
        # The instant after the step: the next rows' frames, and the final ones of UAVs that just left.
        frames = env.render_variants(variants)
        after_pose = env.pose()
        for i in np.flatnonzero(flying & ~env.active):
            final_depth = schema.depth_to_millimetres(frames[:, i])
            finals[int(i)] = {"depth": final_depth, "d_min": frame_minimum(final_depth[None])[0],
                              "pose": after_pose[i], "velocity": next_obs["velocity"][i], "goal": next_obs["goal"][i]}
        obs = next_obs
        raise_if_interrupted()
        if truncated.any():
            break
    rows = {name: np.concatenate([s[name] for s in steps]) for name in steps[0]}
    order = np.lexsort((rows["step"], rows["agent"]))  # (agent, step): each UAV's frames contiguous
    rows = {name: values[order] for name, values in rows.items()}
    rows["episode"] = np.full(len(order), episode, dtype=np.int64)
    final = {name: np.stack([finals[i][name] for i in sorted(finals)]) for name in schema.FINAL_OBSERVATION}
    return rows, episode_entry(env, variants, episode, reset_seed, policy_seed), final


def frame_minimum(depth_mm: np.ndarray) -> np.ndarray:
    """``d_min`` [rows, V] in metres of stored frames [rows, V, H, W]."""
    return schema.millimetres_to_metres(depth_mm.reshape(*depth_mm.shape[:2], -1).min(axis=2))


def episode_entry(env, variants: list[str], episode: int, reset_seed: int, policy_seed: int) -> dict:
    scene = env.scene_record()
    records = env.records()
    return {
        "episode": episode, "reset_seed": reset_seed, "policy_seed": policy_seed, "steps": env.step_count,
        "start": scene["starts"], "goal_position": scene["goals"],
        "obstacle_position": np.asarray(scene["obstacle_positions"]).reshape(-1, 3),
        "obstacle_yaw": scene["obstacle_yaws"],
        # "none" has no obstacles; its row of the table says so per obstacle slot.
        "obstacle_shape": [env.variant_shapes(name) or ["none"] * len(scene["obstacle_yaws"]) for name in variants],
        "outcome": [r["outcome"] for r in records],
        "path_length": [r["path_length"] for r in records],
        "flight_time": [r["flight_time"] for r in records],
        "start_goal_distance": [r["start_goal_distance"] for r in records],
    }
