"""Standard interfaces over MultiUAVEnv: Gymnasium (one UAV), PettingZoo Parallel and a Gymnasium
vector env (all UAVs), registered as ``crl/SingleUAV-v0`` and ``crl/MultiUAV-v0`` (``registration``).

Options every adapter takes besides the ``SimConfig`` fields:

- ``render_mode="rgb_array"``: ``render()`` draws depth views beside a top-down map of every UAV's
  trail (the picture ``crl sim preview`` writes), so ``gymnasium.wrappers.RecordVideo`` works: the
  single-UAV env shows its agent's view, the fleet envs every UAV's. One view keeps the single-UAV
  picture small, and a video's encoding time is in proportion to its pixels.
- ``observation="box"``: one flat float32 vector per UAV (``gymnasium.spaces.flatten`` of the
  Dict: depth, goal, velocity) for libraries and wrappers that take only Box observations.
- ``black_death=True`` (multi-UAV): a UAV that arrived or crashed stays in ``agents`` until the
  episode ends, with zero observations and zero reward, and its actions are ignored. Every agent
  is then done on the same step, which SuperSuit's ``pettingzoo_env_to_vec_env_v1`` requires.

``info["is_success"]`` is set on the step a UAV's episode ends (True when it arrived), which
Stable-Baselines3 reads for its success rate.
"""

from __future__ import annotations

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from pettingzoo import ParallelEnv

from crl.config import SimConfig, merge
from crl.errors import UserError, check_choice
from crl.sim.builtin_policies import ScriptedPolicy
from crl.sim.env import MultiUAVEnv
from crl.sim.preview import FlightPainter

OBSERVATIONS = ("dict", "box")
RENDER_MODES = ["rgb_array"]
RENDER_FPS = 5  # one frame per 0.2 s control step
STATE_BOUND = 1000.0
"""Loose bound of every global-state entry (m, m/s, rad); the arena is tens of metres."""


def observation_space(config: SimConfig, observation: str = "dict") -> spaces.Space:
    """One UAV's observation space, the same in every adapter, so a model trained on one loads on
    another. Depth's lower bound is 0, not ``depth_min``: black death's empty observation is zeros."""
    check_choice("observation", observation, OBSERVATIONS)
    size = config.image_size
    dict_space = spaces.Dict({
        "depth": spaces.Box(0.0, config.depth_max, (config.stack, size, size), np.float32),
        # Loose physical bounds: no UAV flies 50 m/s, no goal is 100 m away.
        "velocity": spaces.Box(-50.0, 50.0, (3,), np.float32),
        "goal": spaces.Box(-100.0, 100.0, (3,), np.float32),
    })
    return spaces.flatten_space(dict_space) if observation == "box" else dict_space


def action_space() -> spaces.Box:
    return spaces.Box(-1.0, 1.0, (3,), np.float32)


def state_space(config: SimConfig) -> spaces.Box:
    return spaces.Box(-STATE_BOUND, STATE_BOUND, (13 * config.num_uavs + 3 * config.num_obstacles,), np.float32)


def global_state(env: MultiUAVEnv) -> np.ndarray:
    """The world in one vector, for centralised critics (MAPPO, QMIX).

    Per UAV, in world coordinates: position (3), roll/pitch/yaw (3), velocity (3), goal minus
    position (3), still flying (1); then every obstacle centre (3 each).
    """
    s = env.state
    per_uav = np.concatenate([s.position, s.euler, s.velocity, env.scene.goals - s.position,
                              env.active[:, None].astype(np.float64)], axis=1)
    values = np.concatenate([per_uav.ravel(), np.asarray(env.scene.obstacle_positions, np.float64).ravel()])
    return np.clip(values, -STATE_BOUND, STATE_BOUND).astype(np.float32)


def episode_info(outcome: str, truncated: bool) -> dict:
    """The info of the step a UAV's episode ended on."""
    info = {"outcome": outcome, "is_success": outcome == "arrived"}
    if truncated:  # Stable-Baselines3 bootstraps from the final observation when it sees this
        info["TimeLimit.truncated"] = True
    return info


class TimeLimitOutcome(gymnasium.Wrapper, gymnasium.utils.RecordConstructorArgs):
    """Outside ``TimeLimit`` (the registry puts it there): a step that only the time limit ended says
    ``outcome: timeout`` and ``is_success: False``, as the env's own limit does, so SB3's success rate
    counts the episode. The env can't see a ``max_episode_steps`` shorter than its ``max_steps``."""

    def __init__(self, env: gymnasium.Env):
        gymnasium.utils.RecordConstructorArgs.__init__(self)
        gymnasium.Wrapper.__init__(self, env)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if truncated and "is_success" not in info:
            info = {**info, **episode_info("timeout", truncated=True)}
        return obs, reward, terminated, truncated, info


class _Picture:
    """``render()`` for an adapter: the depth views and top-down map with each UAV's trail so far
    (``crl.sim.preview.FlightPainter``); keeps no trails without a render mode."""

    def __init__(self, env: MultiUAVEnv, render_mode: str | None):
        if render_mode is not None:
            check_choice("render_mode", render_mode, RENDER_MODES)
        self.render_mode = render_mode
        self.painter = FlightPainter(env) if render_mode is not None else None

    def restart(self) -> None:
        if self.painter is not None:
            self.painter.restart()

    def advance(self) -> None:
        if self.painter is not None:
            self.painter.advance()

    def draw(self, obs: dict[str, np.ndarray], uavs: list[int] | None = None) -> np.ndarray | None:
        return None if self.painter is None else self.painter.draw(obs, uavs)


class _Rebuilt:
    """Pickled as the arguments it was made with (SuperSuit and SB3 copy envs by pickling;
    PyBullet clients can't be), so a copy is a fresh env of the same settings."""

    def _remember(self, **kwargs) -> None:
        self._init_kwargs = kwargs

    def __getstate__(self):
        return self._init_kwargs

    def __setstate__(self, state):
        self.__init__(**state)


class SingleUAVGymEnv(_Rebuilt, gymnasium.Env):
    """One UAV is the agent (UAV 0, or ``reset(options={"agent": i})``); the others fly the scripted policy.

    The option is how a recorded flight of any UAV replays: the world's reset seed and the flown UAV
    (what the Minari export stores per episode) give that UAV's episode again.
    """

    metadata = {"render_modes": RENDER_MODES, "render_fps": RENDER_FPS}

    def __init__(self, render_mode: str | None = None, observation: str = "dict", **sim_options):
        self._remember(render_mode=render_mode, observation=observation, **sim_options)
        self.config = merge(SimConfig(), sim_options)
        self.env = MultiUAVEnv(self.config)
        self.others = ScriptedPolicy(self.config)
        self.observation = observation
        self._dict_space = observation_space(self.config)
        self.observation_space = observation_space(self.config, observation)
        self.action_space = action_space()
        self.render_mode = render_mode
        self._picture = _Picture(self.env, render_mode)
        self.agent = 0

    def _agent_obs(self):
        obs = {key: value[self.agent] for key, value in self._obs.items()}
        return spaces.flatten(self._dict_space, obs) if self.observation == "box" else obs

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        agent = (options or {}).get("agent", 0)
        if not (isinstance(agent, (int, np.integer)) and 0 <= agent < self.config.num_uavs):
            raise UserError(f"reset option agent {agent!r} is not a UAV of this world (0..{self.config.num_uavs - 1})")
        self.agent = int(agent)
        self._obs = self.env.reset(seed=seed)
        self._picture.restart()
        return self._agent_obs(), {}

    def step(self, action):
        i = self.agent
        actions = self.others.act(self._obs)
        actions[i] = np.asarray(action, dtype=np.float32)
        self._obs, reward, terminated, truncated, info = self.env.step(actions)
        self._picture.advance()
        done = bool(terminated[i] or truncated[i])
        step_info = episode_info(info["outcome"][i], bool(truncated[i])) if done else {"outcome": info["outcome"][i]}
        return self._agent_obs(), float(reward[i]), bool(terminated[i]), bool(truncated[i]), step_info

    def render(self):
        return self._picture.draw(self._obs, [self.agent])

    def close(self):
        self.env.close()


class MultiUAVParallelEnv(_Rebuilt, ParallelEnv):
    """Every UAV is an agent acting on its own observation; agents leave when they arrive or crash
    (or, with ``black_death``, stay with zero observations until the episode ends)."""

    metadata = {"render_modes": RENDER_MODES, "render_fps": RENDER_FPS, "name": "crl_multi_uav_v0"}

    def __init__(self, render_mode: str | None = None, observation: str = "dict", black_death: bool = False,
                 **sim_options):
        self._remember(render_mode=render_mode, observation=observation, black_death=black_death, **sim_options)
        self.config = merge(SimConfig(), sim_options)
        self.env = MultiUAVEnv(self.config)
        self.observation, self.black_death = observation, bool(black_death)
        self.possible_agents = [f"uav_{i}" for i in range(self.config.num_uavs)]
        self.agents: list[str] = []
        self.render_mode = render_mode
        self.state_space = state_space(self.config)
        self._dict_space = observation_space(self.config)
        self._space = observation_space(self.config, observation)
        self._action_space = action_space()
        self._empty = {key: np.zeros(space.shape, space.dtype) for key, space in self._dict_space.spaces.items()}
        self._picture = _Picture(self.env, render_mode)
        self._obs = None

    def observation_space(self, agent: str) -> spaces.Space:
        return self._space  # one object for every agent, as PettingZoo's API test wants

    def action_space(self, agent: str) -> spaces.Box:
        return self._action_space

    def _agent_obs(self, i: int, empty: bool = False):
        obs = self._empty if empty else {key: value[i] for key, value in self._obs.items()}
        return spaces.flatten(self._dict_space, obs) if self.observation == "box" else obs

    def reset(self, seed: int | None = None, options: dict | None = None):
        self._obs = self.env.reset(seed=seed)
        self._picture.restart()
        self.agents = list(self.possible_agents)
        return {a: self._agent_obs(i) for i, a in enumerate(self.possible_agents)}, {a: {} for a in self.agents}

    def step(self, actions: dict[str, np.ndarray]):
        batch = np.zeros((self.config.num_uavs, 3), np.float32)
        for agent, action in actions.items():
            batch[self.possible_agents.index(agent)] = action
        was_flying = self.env.active.copy()
        self._obs, reward, terminated, truncated, info = self.env.step(batch)
        self._picture.advance()
        if self.black_death:
            return self._step_black_death(was_flying, reward, terminated, truncated, info["outcome"])
        live = list(self.agents)
        index = {a: self.possible_agents.index(a) for a in live}
        ended = {a: bool(terminated[index[a]] or truncated[index[a]]) for a in live}
        result = (
            {a: self._agent_obs(index[a]) for a in live},
            {a: float(reward[index[a]]) for a in live},
            {a: bool(terminated[index[a]]) for a in live},
            {a: bool(truncated[index[a]]) for a in live},
            {a: episode_info(info["outcome"][index[a]], bool(truncated[index[a]])) if ended[a]
             else {"outcome": info["outcome"][index[a]]} for a in live},
        )
        self.agents = [a for a in live if info["active"][index[a]]]
        return result

    def _step_black_death(self, was_flying, reward, terminated, truncated, outcomes):
        """All agents stay until every UAV is done; then all are done at once.

        A UAV that finished earlier reports ``terminated`` at the end (its empty observations are
        an absorbing state worth nothing); one still flying at the time limit reports ``truncated``.
        """
        episode_over = not self.env.active.any()
        observations, rewards, terminations, truncations, infos = {}, {}, {}, {}, {}
        for i, agent in enumerate(self.possible_agents):
            observations[agent] = self._agent_obs(i, empty=not self.env.active[i])
            rewards[agent] = float(reward[i]) if was_flying[i] else 0.0
            truncations[agent] = episode_over and bool(truncated[i])
            terminations[agent] = episode_over and not truncations[agent]
            infos[agent] = episode_info(outcomes[i], truncations[agent]) if episode_over else {"outcome": outcomes[i]}
        if episode_over:
            self.agents = []
        return observations, rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        if self._obs is None:
            raise RuntimeError("call reset() before state()")
        return global_state(self.env)

    def render(self):
        return self._picture.draw(self._obs)

    def close(self):
        self.env.close()


class MultiUAVVectorEnv(_Rebuilt, gymnasium.vector.VectorEnv):
    """All UAVs as one Gymnasium vector env (``num_envs`` = UAVs) for one shared policy.

    Black-death semantics (see the module docstring); the world resets when every UAV is done,
    in the same step (``autoreset_mode`` SAME_STEP: ``infos["final_obs"]`` holds the last observations).
    """

    metadata = {"render_modes": RENDER_MODES, "render_fps": RENDER_FPS, "autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, render_mode: str | None = None, observation: str = "dict", num_envs: int = 1,
                 max_episode_steps: int | None = None, **sim_options):
        # gymnasium.make_vec passes num_envs (1 unless given) and the spec's max_episode_steps.
        if num_envs != 1 and sim_options.setdefault("num_uavs", num_envs) != num_envs:
            raise UserError(f"num_envs {num_envs} differs from num_uavs {sim_options['num_uavs']}; "
                            "this vector env has one sub-env per UAV, so give one of them")
        if max_episode_steps is not None:
            sim_options.setdefault("max_steps", max_episode_steps)
        self._remember(render_mode=render_mode, observation=observation, **sim_options)
        self.parallel = MultiUAVParallelEnv(render_mode, observation, black_death=True, **sim_options)
        agents = self.parallel.possible_agents
        self.num_envs = len(agents)
        self.render_mode = render_mode
        self.single_observation_space = self.parallel.observation_space(agents[0])
        self.single_action_space = self.parallel.action_space(agents[0])
        self.observation_space = gymnasium.vector.utils.batch_space(self.single_observation_space, self.num_envs)
        self.action_space = gymnasium.vector.utils.batch_space(self.single_action_space, self.num_envs)

    def _batch(self, per_agent: dict) -> list:
        return [per_agent[agent] for agent in self.parallel.possible_agents]

    def _stack(self, observations: dict):
        return gymnasium.vector.utils.concatenate(
            self.single_observation_space, self._batch(observations),
            gymnasium.vector.utils.create_empty_array(self.single_observation_space, self.num_envs))

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        observations, _ = self.parallel.reset(seed=seed, options=options)
        return self._stack(observations), {}

    def step(self, actions):
        agents = self.parallel.possible_agents
        observations, rewards, terminations, truncations, infos = self.parallel.step(
            {agent: np.asarray(actions[i]) for i, agent in enumerate(agents)})
        batch_infos: dict = {}
        for i, info in enumerate(self._batch(infos)):
            batch_infos = self._add_info(batch_infos, info, i)
        obs = self._stack(observations)
        terminated = np.array(self._batch(terminations), bool)
        truncated = np.array(self._batch(truncations), bool)
        if not self.parallel.agents:  # every UAV is done: start the next episode in the same step
            batch_infos["final_obs"], batch_infos["final_info"] = obs, dict(batch_infos)
            obs, _ = self.reset()
        return obs, np.array(self._batch(rewards), np.float32), terminated, truncated, batch_infos

    def state(self) -> np.ndarray:
        return self.parallel.state()

    def render(self):
        return self.parallel.render()

    def close_extras(self, **kwargs):
        self.parallel.close()
