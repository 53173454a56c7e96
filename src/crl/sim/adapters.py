"""Standard interfaces over MultiUAVEnv: Gymnasium (one UAV) and PettingZoo Parallel (all UAVs)."""

from __future__ import annotations

import functools

import gymnasium
import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from crl.config import SimConfig, merge
from crl.sim.env import MultiUAVEnv
from crl.sim.builtin_policies import ScriptedPolicy


def _observation_space(config: SimConfig) -> spaces.Dict:
    size = config.image_size
    return spaces.Dict({
        "depth": spaces.Box(config.depth_min, config.depth_max, (config.stack, size, size), np.float32),
        # Loose physical bounds: no UAV flies 50 m/s, no goal is 100 m away.
        "velocity": spaces.Box(-50.0, 50.0, (3,), np.float32),
        "goal": spaces.Box(-100.0, 100.0, (3,), np.float32),
    })


def _action_space() -> spaces.Box:
    return spaces.Box(-1.0, 1.0, (3,), np.float32)


def _agent_obs(obs: dict[str, np.ndarray], i: int) -> dict[str, np.ndarray]:
    return {key: value[i] for key, value in obs.items()}


class SingleUAVGymEnv(gymnasium.Env):
    """UAV 0 is the agent; the other UAVs fly the scripted policy."""

    metadata = {"render_modes": []}

    def __init__(self, **sim_options):
        self.config = merge(SimConfig(), sim_options)
        self.env = MultiUAVEnv(self.config)
        self.others = ScriptedPolicy(self.config)
        self.observation_space = _observation_space(self.config)
        self.action_space = _action_space()

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._obs = self.env.reset(seed=seed)
        return _agent_obs(self._obs, 0), {}

    def step(self, action):
        actions = self.others.act(self._obs)
        actions[0] = np.asarray(action, dtype=np.float32)
        self._obs, reward, terminated, truncated, info = self.env.step(actions)
        return (_agent_obs(self._obs, 0), float(reward[0]), bool(terminated[0]), bool(truncated[0]),
                {"outcome": info["outcome"][0]})

    def close(self):
        self.env.close()


class MultiUAVParallelEnv(ParallelEnv):
    """Every UAV is an agent acting on its own observation; agents leave when they arrive or crash."""

    metadata = {"render_modes": [], "name": "crl_multi_uav_v0"}

    def __init__(self, **sim_options):
        self.config = merge(SimConfig(), sim_options)
        self.env = MultiUAVEnv(self.config)
        self.possible_agents = [f"uav_{i}" for i in range(self.config.num_uavs)]
        self.agents: list[str] = []
        self.render_mode = None

    @functools.lru_cache(maxsize=None)
    def observation_space(self, agent: str) -> spaces.Dict:
        return _observation_space(self.config)

    @functools.lru_cache(maxsize=None)
    def action_space(self, agent: str) -> spaces.Box:
        return _action_space()

    def reset(self, seed: int | None = None, options: dict | None = None):
        obs = self.env.reset(seed=seed)
        self.agents = list(self.possible_agents)
        return {a: _agent_obs(obs, i) for i, a in enumerate(self.possible_agents)}, {a: {} for a in self.agents}

    def step(self, actions: dict[str, np.ndarray]):
        batch = np.zeros((self.config.num_uavs, 3), np.float32)
        for agent, action in actions.items():
            batch[self.possible_agents.index(agent)] = action
        obs, reward, terminated, truncated, info = self.env.step(batch)
        live = list(self.agents)
        index = {a: self.possible_agents.index(a) for a in live}
        result = (
            {a: _agent_obs(obs, index[a]) for a in live},
            {a: float(reward[index[a]]) for a in live},
            {a: bool(terminated[index[a]]) for a in live},
            {a: bool(truncated[index[a]]) for a in live},
            {a: {"outcome": info["outcome"][index[a]]} for a in live},
        )
        self.agents = [a for a in live if info["active"][index[a]]]
        return result

    def close(self):
        self.env.close()
