"""Flying one env with the agent: where env and agent meet, filling the replay buffer as they go."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from crl.finetune.agent import SACAgent
from crl.sim import MultiUAVEnv
from crl.sim.builtin_policies import bind_world
from crl.sim.world import CRASHES


@dataclass
class EpisodeStats:
    returns: np.ndarray
    outcomes: list[str]
    steps: int
    uav_steps: int

    @property
    def success_rate(self) -> float:
        return outcome_rates(self.outcomes)["success_rate"]

    @property
    def collision_rate(self) -> float:
        return outcome_rates(self.outcomes)["collision_rate"]

    @property
    def timeout_rate(self) -> float:
        return outcome_rates(self.outcomes)["timeout_rate"]


def outcome_rates(outcomes: list[str]) -> dict[str, float]:
    """Shares of arrivals, crashes (any kind) and timeouts among per-UAV outcomes."""
    return {"success_rate": float(np.mean([o == "arrived" for o in outcomes])),
            "collision_rate": float(np.mean([o in CRASHES for o in outcomes])),
            "timeout_rate": float(np.mean([o == "timeout" for o in outcomes]))}


class Rollout:
    """Flies one env with the agent and fills the replay buffer; the only place env and agent meet."""

    def __init__(self, env: MultiUAVEnv, agent: SACAgent, buffer, other_variants: list[str], device: torch.device):
        self.env, self.agent, self.buffer = env, agent, buffer
        self.other_variants, self.device = other_variants, device

    def _tensor(self, array: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(array, dtype=torch.float32, device=self.device)

    def _features(self, depth: np.ndarray) -> torch.Tensor:
        return self.agent.encode(self._tensor(depth))

    def _actions(self, obs: dict, features: torch.Tensor, sample: bool) -> np.ndarray:
        actions = self.agent.act_on_features(features, self._tensor(obs["goal"]), self._tensor(obs["velocity"]), sample)
        return actions.cpu().numpy().astype(np.float32)

    def _variant_frames(self) -> np.ndarray:
        """This instant under every other variant, [N, V, H, W]."""
        return self.env.render_variants(self.other_variants).transpose(1, 0, 2, 3)

    def run(self, seed: int, random_actions: np.random.Generator | None = None, learn: bool = True,
            teacher=None, teacher_share: float = 0.0, mixing: np.random.Generator | None = None) -> EpisodeStats:
        """One episode. ``random_actions``: act uniformly at random with it (warm-up). ``learn``: store transitions
        and sample actions from the policy; else act with the policy's mean and store nothing (evaluation).
        ``teacher`` (imitation): a policy planning on the env (the oracle) labels every step, the stored action is
        its label, and each UAV flies the label with probability ``teacher_share`` (drawn from ``mixing``), else
        the policy's mean action."""
        env, buffer = self.env, self.buffer
        obs = env.reset(seed=seed)
        bind_world(teacher, env)
        features = self._features(obs["depth"])
        n = env.num_uavs
        keep_variants = learn and bool(self.other_variants)
        if keep_variants:
            variants = np.repeat(self._variant_frames()[:, :, None], env.config.stack, axis=2)  # [N, V, S, H, W]
        returns = np.zeros(n)
        uav_steps = 0
        info = {"outcome": list(env.outcomes)}
        while env.active.any():
            flying = env.active.copy()
            if random_actions is not None:
                actions = random_actions.uniform(-1.0, 1.0, size=(n, 3)).astype(np.float32)
            else:
                actions = self._actions(obs, features, sample=learn and teacher is None)
            labels = actions
            if teacher is not None:
                labels = teacher.act(obs)
                actions = np.where((mixing.random(n) < teacher_share)[:, None], labels, actions)
            next_obs, reward, terminated, truncated, info = env.step(actions)
            next_features = features.clone()
            next_features[torch.as_tensor(flying, device=self.device)] = self._features(next_obs["depth"][flying])
            returns += reward
            uav_steps += int(flying.sum())
            if learn:
                rows = np.flatnonzero(flying)
                common = dict(goal=obs["goal"][rows], velocity=obs["velocity"][rows], action=labels[rows],
                              reward=reward[rows], terminated=terminated[rows], next_goal=next_obs["goal"][rows],
                              next_velocity=next_obs["velocity"][rows])
                if self.agent.uses_images:
                    extra = {"variants": variants[rows]} if keep_variants else {}
                    buffer.add(depth=obs["depth"][rows], next_depth=next_obs["depth"][rows], **common, **extra)
                else:
                    buffer.add(features=features[rows].cpu().numpy(), next_features=next_features[rows].cpu().numpy(),
                               **common)
                if keep_variants:
                    frames = self._variant_frames()
                    variants[flying] = np.concatenate([variants[flying, :, 1:], frames[flying][:, :, None]], axis=2)
            obs, features = next_obs, next_features
        return EpisodeStats(returns, list(info["outcome"]), env.step_count, uav_steps)
