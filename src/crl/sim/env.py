"""MultiUAVEnv: N UAVs in one world, batched over the leading UAV axis.

The env wires separate parts together: a scene layout and crash checks (``world``), the
dynamics (``dynamics``), a depth camera over one render scene per obstacle variant
(``camera``), a weather model (``weather``) and the reward (``world.step_reward``).
"""

from __future__ import annotations

import numpy as np

from crl.config import SimConfig, validate
from crl.errors import UserError, check_choice
from crl.sim import geometry, weather
from crl.sim.camera import DepthCamera, VariantScene
from crl.sim.dynamics import UAVState, make_dynamics, scale_actions
from crl.sim.shapes import SHAPES, scene_shapes, variant_names
from crl.sim.world import CRASHES, Scene, detect_crashes, sample_scene, step_reward

MIXED_DRAW_STREAM = 6
"""Seed stream of a variant's shape draw (only ``mixed`` draws): a constant, so that registering a shape
shifts nothing (it was the position of ``mixed`` among the six paper shapes, kept so old datasets regenerate)."""


def check_sim(config: SimConfig, variants=()) -> None:
    """The registered names a world needs: its shape, ``mixed_shapes``, weather and any obstacle variants."""
    validate(config)
    check_choice("shape", config.shape, SHAPES.names() + ("mixed",))
    for name in config.mixed_shapes:
        SHAPES.check(name)
    weather.WEATHERS.check(config.weather)
    for name in variants:
        check_choice("variant", name, variant_names())
    if variants and variants[0] == "none":
        raise UserError("first variant 'none' is the one the UAVs fly with, and has no obstacles; put a shape first")


class MultiUAVEnv:
    """Every UAV acts on its own observation; the env steps them together at 5 Hz."""

    crash_checks_per_step = 4  # sub-samples of each 0.2 s step for crash and arrival checks

    def __init__(self, config: SimConfig | None = None):
        self.config = config or SimConfig()
        check_sim(self.config)
        self.num_uavs = self.config.num_uavs
        self.dynamics = make_dynamics(self.config)
        self.camera = DepthCamera(self.config)
        self._scenes: dict[str, VariantScene] = {}
        self._scene_episode: dict[str, int] = {}
        self._seed_rng = np.random.default_rng(self.config.seed)
        self.episode_seed: int | None = None
        self._episode_id = 0
        self._pose_version = 0
        self.scene: Scene | None = None

    # ------------------------------------------------------------------ episode
    def reset(self, seed: int | None = None, scene: Scene | None = None) -> dict[str, np.ndarray]:
        """Start an episode; the same ``seed`` gives the same episode bit for bit.

        ``scene`` replaces the sampled layout (hand-made test and evaluation scenes).
        """
        cfg = self.config
        if seed is not None:  # later unseeded resets continue from this seed
            self._seed_rng = np.random.default_rng(int(seed))
            self.episode_seed = int(seed)
        else:
            self.episode_seed = int(self._seed_rng.integers(2**31))
        self._episode_id += 1
        self.scene = scene or sample_scene(cfg, np.random.default_rng([self.episode_seed, 0]))
        n = self.num_uavs
        if len(self.scene.starts) != n:
            raise ValueError(f"scene has {len(self.scene.starts)} UAVs, the config {n}")
        euler = np.zeros((n, 3))
        euler[:, 2] = self.scene.start_yaws
        self.state = UAVState(self.scene.starts.copy(), np.zeros((n, 3)), euler)
        self.dynamics.reset()
        self.active = np.ones(n, bool)
        self.step_count = 0
        self.outcomes = ["flying"] * n
        self.path_length = np.zeros(n)
        self.flight_time = np.zeros(n)
        self.start_goal_distance = np.linalg.norm(self.scene.goals - self.scene.starts, axis=1)
        self._goal_distance = self.start_goal_distance.copy()
        self._visible = self.active.copy()
        self._new_instant()
        frame = self._frames(cfg.shape, self._visible)
        self._stack = np.repeat(frame[:, None], cfg.stack, axis=1)
        return self._observation()

    def step(self, actions: np.ndarray):
        """Advance 0.2 s. Returns obs, reward [N], terminated [N], truncated [N], info."""
        cfg = self.config
        actions = np.asarray(actions, dtype=np.float64)
        if actions.shape != (self.num_uavs, 3):
            raise ValueError(f"actions must have shape ({self.num_uavs}, 3), got {actions.shape}")
        was_active = self.active.copy()
        moving = was_active.copy()
        command = scale_actions(actions, cfg)
        substeps = max(1, round(cfg.control_period * cfg.physics_hz))
        dt = cfg.control_period / substeps
        check_every = max(1, substeps // self.crash_checks_per_step)
        arrived = np.zeros(self.num_uavs, bool)
        crashed = np.zeros(self.num_uavs, bool)
        last_position = self.state.position.copy()
        remaining = substeps
        while remaining > 0:
            steps = min(check_every, remaining)
            remaining -= steps
            self.dynamics.advance(self.state, command, dt, steps, moving)
            position = self.state.position
            self.path_length += moving * np.linalg.norm(position - last_position, axis=1)
            self.flight_time += moving * steps * dt
            last_position = position.copy()
            kinds = detect_crashes(position, moving, self.scene, cfg)
            distance = np.linalg.norm(self.scene.goals - position, axis=1)
            for i in np.flatnonzero(moving):
                if kinds[i]:
                    crashed[i], moving[i], self.outcomes[i] = True, False, kinds[i]
                elif distance[i] < cfg.arrival_radius:
                    arrived[i], moving[i], self.outcomes[i] = True, False, "arrived"
        self.step_count += 1
        self._pose_version += 1
        self._visible = was_active
        self._new_instant()
        frame = self._frames(cfg.shape, was_active)
        # A new array each step (never written in place), so observations can be handed out uncopied.
        stack = np.concatenate([self._stack[:, 1:], frame[:, None]], axis=1)
        stack[~was_active] = self._stack[~was_active]
        self._stack = stack
        d_min = self._stack[:, -1].reshape(self.num_uavs, -1).min(axis=1)
        distance = np.linalg.norm(self.scene.goals - self.state.position, axis=1)
        reward = step_reward(self._goal_distance, distance, arrived, crashed, d_min, cfg) * was_active
        self._goal_distance = np.where(was_active, distance, self._goal_distance)
        terminated = arrived | crashed
        truncated = moving & (self.step_count >= cfg.max_steps)
        for i in np.flatnonzero(truncated):
            self.outcomes[i] = "timeout"
        self.active = moving & ~truncated
        info = {"active": self.active.copy(), "outcome": list(self.outcomes), "d_min": d_min,
                "step": self.step_count}
        return self._observation(), reward.astype(np.float32), terminated, truncated, info

    # ------------------------------------------------------------------ intervention
    def render_variants(self, variants: list[str]) -> np.ndarray:
        """Depth [V, N, H, W] of the current instant once per obstacle variant, poses unchanged.

        Same weather draws for every variant; no effect on the flight. UAVs out of the
        episode repeat their last frame.
        """
        for name in variants:
            check_choice("variant", name, variant_names())
        out = np.empty((len(variants), self.num_uavs) + self._stack.shape[2:], np.float32)
        for v, name in enumerate(variants):
            out[v] = self._frames(name, self._visible)
            out[v, ~self._visible] = self._stack[~self._visible, -1]
        return out

    def variant_shapes(self, variant: str) -> list[str]:
        """Obstacle shapes of this episode's scene under ``variant`` (same poses)."""
        check_choice("variant", variant, variant_names())
        if variant == self.config.shape:
            return list(self.scene.obstacle_shapes)
        rng = np.random.default_rng([self.episode_seed, 2, MIXED_DRAW_STREAM])
        return scene_shapes(variant, len(self.scene.obstacle_shapes), rng, self.config.mixed_shapes)

    # ------------------------------------------------------------------ state
    def pose(self) -> np.ndarray:
        """World-frame x, y, z, roll, pitch, yaw per UAV, [N, 6] float32."""
        return np.concatenate([self.state.position, self.state.euler], axis=1).astype(np.float32)

    def scene_record(self) -> dict:
        s = self.scene
        return {"seed": self.episode_seed, "starts": s.starts.copy(), "goals": s.goals.copy(),
                "obstacle_positions": s.obstacle_positions.copy(), "obstacle_yaws": s.obstacle_yaws.copy(),
                "obstacle_shapes": list(s.obstacle_shapes)}

    def records(self) -> list[dict]:
        """Per-UAV trial records for the metrics."""
        return [{"agent": i, "outcome": self.outcomes[i], "path_length": float(self.path_length[i]),
                 "flight_time": float(self.flight_time[i]),
                 "start_goal_distance": float(self.start_goal_distance[i]),
                 "crashed": self.outcomes[i] in CRASHES}
                for i in range(self.num_uavs)]

    def close(self) -> None:
        for scene in self._scenes.values():
            scene.close()
        self._scenes.clear()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ------------------------------------------------------------------ internals
    def _observation(self) -> dict[str, np.ndarray]:
        yaw = self.state.euler[:, 2]
        return {
            "depth": self._stack,
            "velocity": geometry.world_to_heading(self.state.velocity, yaw).astype(np.float32),
            "goal": geometry.world_to_heading(self.scene.goals - self.state.position, yaw).astype(np.float32),
        }

    def _new_instant(self) -> None:
        """Draw this instant's weather once; every variant rendered now shares it."""
        cfg = self.config
        shape = (self.num_uavs, cfg.image_size, cfg.image_size)
        rng = np.random.default_rng([self.episode_seed, 1, self.step_count])
        self._noise = weather.sample_noise(cfg.weather, cfg.weather_intensity, cfg.sensor_noise, shape, rng)
        self._clean: dict[str, np.ndarray] = {}

    def _frames(self, variant: str, which: np.ndarray) -> np.ndarray:
        """Weather-corrupted depth [N, H, W] of ``variant`` for the UAVs in ``which``."""
        cfg = self.config
        if variant not in self._clean:
            scene = self._render_scene(variant)
            scene.sync(self.state.position, self.state.euler, self._visible, self._pose_version)
            views = self.camera.view_matrices(self.state.position, self.state.euler)
            clean = np.full((self.num_uavs, cfg.image_size, cfg.image_size), cfg.depth_max, np.float32)
            for i in np.flatnonzero(which):
                clean[i] = self.camera.to_depth(scene.zbuffer(views[i], self.camera.projection))
            self._clean[variant] = clean
        return weather.corrupt(self._clean[variant], self._noise, cfg.depth_min, cfg.depth_max)

    def _render_scene(self, variant: str) -> VariantScene:
        if variant not in self._scenes:
            self._scenes[variant] = VariantScene(self.config, self.num_uavs)
        scene = self._scenes[variant]
        if self._scene_episode.get(variant) != self._episode_id:
            s = self.scene
            scene.set_obstacles(self.variant_shapes(variant), s.obstacle_positions, s.obstacle_yaws)
            scene.synced_version = -1
            self._scene_episode[variant] = self._episode_id
        return scene
