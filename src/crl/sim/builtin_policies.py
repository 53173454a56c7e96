"""Policies that need no training: scripted goal seeking with depth avoidance, the same goal seeking
blind to obstacles (``seeker``: its obstacle crashes say how often obstacles are in the way), random, and the
privileged ``oracle`` (``crl.sim.oracle``: it plans on the world's true state, so it is bound to the env).

All act on the batched observation of ``MultiUAVEnv`` and return actions [N, 3] in [-1, 1].
The collector and the evaluation fly them by name; trained policies are policy files
(``crl.finetune.policy_file``), and ``crl.finetune.policy_file.make_policy`` resolves either.
"""

from __future__ import annotations

import numpy as np

from crl.config import SimConfig
from crl.errors import UserError
from crl.sim.oracle import OraclePolicy


def seek_goal(obs: dict[str, np.ndarray], config: SimConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(forward speed m/s, vertical action, yaw action) that fly straight at the goal, blind to the view."""
    goal = obs["goal"]
    bearing = np.arctan2(goal[:, 1], goal[:, 0])
    distance = np.linalg.norm(goal, axis=1)
    yaw = np.clip(2.0 * bearing / max(config.max_yaw_rate, 1e-6), -1, 1)
    alignment = np.clip(np.cos(bearing), 0.1, 1)  # slow when badly aligned, never past the goal
    speed = np.minimum(config.max_forward_speed * alignment, 1.5 * distance)
    vertical = np.clip(goal[:, 2] / max(config.max_vertical_speed, 1e-6) * 0.5, -1, 1)
    return speed, vertical, yaw


def to_action(speed: np.ndarray, vertical: np.ndarray, yaw: np.ndarray, config: SimConfig) -> np.ndarray:
    forward = 2 * speed / config.max_forward_speed - 1
    return np.stack([forward, vertical, yaw], -1).astype(np.float32)


class ScriptedPolicy:
    """Fly at the goal; when the view ahead is blocked, slow down and turn to the freer side."""

    name = "scripted"
    caution_distance = 3.5  # m: start avoiding when something is this close ahead
    stop_distance = 1.2  # m: slowest forward speed below this

    def __init__(self, config: SimConfig, seed: int = 0):
        self.config = config

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        frame = obs["depth"][:, -1]
        h, w = frame.shape[-2:]
        # The band around the horizon, where obstacles at flight height project (the ground is below).
        band = frame[:, int(0.2 * h): int(0.55 * h)]
        centre = band[:, :, int(0.3 * w): int(0.7 * w)]
        ahead = centre.reshape(len(frame), -1).min(axis=1)
        left_room = band[:, :, : w // 2].mean(axis=(1, 2))
        right_room = band[:, :, w // 2:].mean(axis=(1, 2))
        speed, vertical, yaw = seek_goal(obs, self.config)
        blocked = ahead < self.caution_distance
        yaw = np.where(blocked, np.where(left_room >= right_room, 1.0, -1.0), yaw)
        clearance = np.clip((ahead - self.stop_distance) / (self.caution_distance - self.stop_distance), 0.05, 1)
        speed = np.minimum(speed, self.config.max_forward_speed * clearance)
        return to_action(speed, vertical, yaw, self.config)


class GoalSeekerPolicy:
    """Straight at the goal, blind to obstacles: its obstacle crashes say how often obstacles are in the way."""

    name = "seeker"

    def __init__(self, config: SimConfig, seed: int = 0):
        self.config = config

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        return to_action(*seek_goal(obs, self.config), self.config)


class RandomPolicy:
    """Uniform actions in [-1, 1]^3, seeded."""

    name = "random"

    def __init__(self, config: SimConfig, seed: int = 0):
        self.rng = np.random.default_rng(seed)

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        return self.rng.uniform(-1, 1, size=(len(obs["goal"]), 3)).astype(np.float32)


BUILT_IN_POLICIES = {policy.name: policy for policy in (ScriptedPolicy, GoalSeekerPolicy, RandomPolicy, OraclePolicy)}
"""Policy names that are not files."""


def bind_world(policy, env) -> None:
    """Hand ``env`` to a policy that plans on the world's true state (the oracle); after every reset."""
    if getattr(policy, "needs_world", False):
        policy.bind(env)


def builtin_policy(name: str, config: SimConfig, seed: int = 0):
    """A fresh built-in policy seeded with ``seed``."""
    if name not in BUILT_IN_POLICIES:
        raise UserError(f"unknown policy {name!r}; choose {', '.join(BUILT_IN_POLICIES)}, or a policy file")
    return BUILT_IN_POLICIES[name](config, seed)
