"""One UAV's flight at a time: the episode view offline-RL code wants (Minari's ``iterate_episodes``,
robomimic's ``demo_N``), read from the row layout.

A UAV episode of ``T`` rows has ``T + 1`` observations: the rows' observations, then the final
observation stored in the ``final`` group (version 2). Version 1 datasets stored no final
observation; their episodes have ``T`` observations and ``has_final`` False.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from crl.data import schema
from crl.data.manifest import open_dataset
from crl.data.shard import open_h5
from crl.errors import check_choice


@dataclass
class UAVEpisode:
    """Observations first, then what the UAV did. ``depth`` is uint16 mm, one frame per variant."""

    episode: int
    agent: int
    reset_seed: int
    outcome: str
    variants: list[str]
    depth: np.ndarray
    """uint16 mm [T + 1, V, H, W] (``[T, ...]`` without a final observation)."""
    pose: np.ndarray
    velocity: np.ndarray
    goal: np.ndarray
    actions: np.ndarray
    """[T, 3] in [-1, 1]."""
    rewards: np.ndarray
    terminations: np.ndarray
    truncations: np.ndarray
    has_final: bool

    def __len__(self) -> int:
        return len(self.actions)

    def observations(self, stack: int, variant: str | None = None) -> dict[str, np.ndarray]:
        """The simulator's observations, as ``crl/SingleUAV-v0`` gives them: ``depth`` float32 metres
        [steps, stack, H, W] of one variant (default: the flown one), ``velocity`` and ``goal`` [steps, 3]."""
        if variant is not None:
            check_choice("variant of this dataset", variant, self.variants)
        index = 0 if variant is None else self.variants.index(variant)
        frames = schema.millimetres_to_metres(self.depth[:, index])
        stacks = np.stack([schema.stack_rows(t, t, stack) for t in range(len(frames))])
        return {"depth": frames[stacks], "velocity": self.velocity.astype(np.float32),
                "goal": self.goal.astype(np.float32)}


def iterate_episodes(path: str | Path) -> Iterator[UAVEpisode]:
    """Every UAV episode of a dataset folder or packed file, ordered by (episode, agent)."""
    dataset = open_dataset(path)
    variants = list(dataset.manifest["variants"])
    for file in dataset.files:
        with open_h5(file) as handle:
            yield from _file_episodes(handle, variants)


def _file_episodes(handle, variants: list[str]) -> Iterator[UAVEpisode]:
    table = handle[schema.EPISODES_GROUP]
    seeds, outcomes = table["reset_seed"][:], table["outcome"][:]
    episode, agent = handle["episode"][:], handle["agent"][:]
    starts = np.flatnonzero(np.r_[True, (episode[1:] != episode[:-1]) | (agent[1:] != agent[:-1])])
    ends = np.r_[starts[1:], len(episode)]
    final = handle.get(schema.FINAL_GROUP)
    first_episode = int(table["episode"][0]) if len(table["episode"]) else 0
    for run, (start, end) in enumerate(zip(starts, ends)):
        e, a = int(episode[start]), int(agent[start])
        rows = {name: handle[name][start:end] for name in ("depth", "pose", "velocity", "goal")}
        if final is not None:  # entry ``run`` is this run's final observation (check verifies the order)
            rows = {name: np.concatenate([values, final[name][run:run + 1]]) for name, values in rows.items()}
        yield UAVEpisode(
            episode=e, agent=a, reset_seed=int(seeds[e - first_episode]),
            outcome=outcomes[e - first_episode][a].decode(), variants=variants,
            depth=rows["depth"], pose=rows["pose"], velocity=rows["velocity"], goal=rows["goal"],
            actions=handle["action"][start:end], rewards=handle["reward"][start:end],
            terminations=handle["terminal"][start:end], truncations=handle["truncated"][start:end],
            has_final=final is not None,
        )
