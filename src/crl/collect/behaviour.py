"""The behaviour policy that flies the UAVs while the collector records them."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Protocol

import numpy as np

from crl.config import SimConfig
from crl.errors import UserError
from crl.policy_source import BUILT_IN, is_file_source, make_policy, source_path


class Policy(Protocol):
    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray: ...


def behaviour_policy(spec: str, sim: SimConfig) -> Callable[[int], Policy]:
    """Check ``spec`` once, up front, and return ``for_episode(seed) -> policy``.

    A fresh policy per episode, seeded from the episode's own seed, keeps each episode a function
    of (base seed, episode index) alone, whichever worker or shard position it lands on.
    """
    if is_file_source(spec) and not Path(source_path(spec)).is_file():
        raise UserError(f"policy {spec!r} is neither {' nor '.join(BUILT_IN)} nor an existing checkpoint file")

    def for_episode(seed: int) -> Policy:
        return make_policy(spec, sim, seed)

    if is_file_source(spec):
        for_episode(0)  # load it once now: a wrong file or a mismatched encoder fails before any work
    return for_episode
