"""The world: seeded scene layout (starts, goals, obstacles) and geometric crash checks."""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass

import numpy as np

from crl.config import SimConfig
from crl.errors import UserError
from crl.sim import geometry
from crl.sim.shapes import SHAPES, Shape, make_shape, scene_shapes

OUTCOMES = ("flying", "arrived", "obstacle", "uav", "floor", "out_of_volume", "timeout")
CRASHES = ("obstacle", "uav", "floor", "out_of_volume")


@dataclass
class Scene:
    starts: np.ndarray  # [N, 3]
    goals: np.ndarray  # [N, 3]
    start_yaws: np.ndarray  # [N], facing the goal
    obstacle_positions: np.ndarray  # [M, 3]
    obstacle_yaws: np.ndarray  # [M]
    obstacle_shapes: list[str]  # flown shapes, one per obstacle

    def obstacles(self, config: SimConfig) -> list[tuple[Shape, np.ndarray, float]]:
        """(shape, centre, yaw) of each obstacle in ``config``'s size and sizing rule."""
        key = (config.obstacle_size, config.shape_sizing)
        if getattr(self, "_obstacles", (None, None))[0] != key:  # built once per scene: a hot path
            self._obstacles = (key, [(obstacle_shape(name, config), pos, float(yaw)) for name, pos, yaw in
                                     zip(self.obstacle_shapes, self.obstacle_positions, self.obstacle_yaws)])
        return self._obstacles[1]


def sample_scene(config: SimConfig, rng: np.random.Generator, max_tries: int = 2000) -> Scene:
    """Starts, goals and obstacles inside the arena's flight band, every two points >= min_separation apart.

    Each start-goal pair is ``start_goal_distance`` apart horizontally, as in the authors' ``generate_points``.
    """
    half_x, half_y = config.arena[0] / 2, config.arena[1] / 2
    low = np.array([-half_x, -half_y, config.flight_band[0]])
    high = np.array([half_x, half_y, config.flight_band[1]])
    shortest, longest = config.start_goal_distance
    points: list[np.ndarray] = []

    def far_enough(point, clearance):
        return all(np.linalg.norm(point - q) >= clearance for q in points)

    def fail(what):
        raise UserError(
            f"can't place {what} in a {list(config.arena)} m arena, band {list(config.flight_band)} m, with "
            f"{config.min_separation} m separation and start-goal distance {list(config.start_goal_distance)} m; "
            "use fewer UAVs or obstacles, or a larger arena")

    starts, goals = [], []
    for _ in range(config.num_uavs):
        for _ in range(max_tries):
            start = rng.uniform(low, high)
            goal = rng.uniform(low, high)
            horizontal = np.linalg.norm(goal[:2] - start[:2])
            if (shortest <= horizontal <= longest and np.linalg.norm(goal - start) >= config.min_separation
                    and far_enough(start, config.min_separation) and far_enough(goal, config.min_separation)):
                break
        else:
            fail(f"{config.num_uavs} UAVs")
        starts.append(start)
        goals.append(goal)
        points += [start, goal]

    clearance = config.min_separation
    obstacles = []
    for _ in range(config.num_obstacles):
        for attempt in range(max_tries):
            if config.obstacles_on_paths and attempt < max_tries // 2:
                i = rng.integers(config.num_uavs)
                along = starts[i] + rng.uniform(0.3, 0.7) * (goals[i] - starts[i])
                centre = np.clip(along + rng.normal(0, 0.4, 3) * [1, 1, 0.5], low, high)
            else:
                centre = rng.uniform(low, high)
            if far_enough(centre, clearance) and all(np.linalg.norm(centre - o) >= clearance for o in obstacles):
                break
        else:
            fail(f"{config.num_obstacles} obstacles")
        obstacles.append(centre)
    starts_arr, goals_arr = np.array(starts), np.array(goals)
    heading = goals_arr - starts_arr
    shape_rng = np.random.default_rng(rng.integers(2**63))
    return Scene(
        starts=starts_arr,
        goals=goals_arr,
        start_yaws=np.arctan2(heading[:, 1], heading[:, 0]),
        obstacle_positions=np.array(obstacles).reshape(-1, 3),
        obstacle_yaws=rng.uniform(-np.pi, np.pi, config.num_obstacles),
        obstacle_shapes=scene_shapes(config.shape, config.num_obstacles, shape_rng, config.mixed_shapes),
    )


def obstacle_shape(name: str, config: SimConfig) -> Shape:
    """The shape an obstacle of this world has (its ``obstacle_size`` and ``shape_sizing``)."""
    if config.shape_sizing == "paths":
        return SHAPES.get(name)(config.obstacle_size * path_scale(name))
    return make_shape(name, config.obstacle_size, config.shape_sizing)


PATHS_AT = {"obstacle_size": 2.0, "num_obstacles": 1}
"""Where the built-in ``path_scale`` values were solved: the study world's 2 m obstacles in ``SimConfig``'s
arena, band, path lengths and placement, one obstacle per layout (so the scale does not follow the suites'
obstacle counts). The scales hardly depend on the size (solved at 1.5, 1.75 and 2 m they differ by under 4 %)."""


@functools.lru_cache(maxsize=4)
def path_layouts(layouts: int = 4000, samples: int = 64, seed: int = 7) -> np.ndarray:
    """Points along every straight start-goal path of ``layouts`` seeded layouts at ``PATHS_AT``, in the frame of
    the one obstacle each places [layouts, UAVs, samples, 3]: the same points for every shape and scale."""
    sim = dataclasses.replace(SimConfig(), **PATHS_AT)
    along = np.linspace(0.0, 1.0, samples)[None, :, None]
    local = []
    for k in range(layouts):
        scene = sample_scene(sim, np.random.default_rng([seed, k]))
        points = scene.starts[:, None] + along * (scene.goals - scene.starts)[:, None]
        local.append(geometry.to_local(points, scene.obstacle_positions[0], scene.obstacle_yaws[0]))
    return np.stack(local)


def path_blocking(shape: Shape, local: np.ndarray, clearance: float) -> float:
    """Share of the paths in ``local`` (``path_layouts``) that pass within ``clearance`` of ``shape``: how often an
    obstacle-blind UAV flying straight at its goal would meet it."""
    near = np.linalg.norm(local, axis=-1).min(axis=-1) < shape.bounding_radius + clearance
    hit = np.zeros(near.shape, bool)
    hit[near] = shape.distance(local[near]).min(axis=-1) < clearance
    return float(hit.mean())


def solve_path_scale(name: str, layouts: int = 4000, reference: str = "cube", iterations: int = 12) -> float:
    """The size multiplier at which shape ``name`` blocks as many paths as the ``reference`` at ``PATHS_AT``.

    Blocking grows with the size (a larger convex shape about the same centre holds the smaller), so bisection
    on [0.5, 2] settles it to ~1e-3 in twelve steps; the paths are shared, so there is no sampling noise
    between two scales. Between two draws of 4,000 layouts the scales move by ~1 % (of 1,500: up to 4 %).
    """
    local, size, clearance = path_layouts(layouts), PATHS_AT["obstacle_size"], SimConfig().collision_radius
    target = path_blocking(SHAPES.get(reference)(size), local, clearance)
    low, high = 0.5, 2.0
    for _ in range(iterations):
        middle = (low + high) / 2
        low, high = (middle, high) if path_blocking(SHAPES.get(name)(size * middle), local, clearance) < target \
            else (low, middle)
    return round((low + high) / 2, 4)


@functools.cache
def path_scale(name: str) -> float:
    """``name``'s ``paths`` multiplier: the class's precomputed value, or solved once per process (a plug-in)."""
    scale = SHAPES.get(name).path_scale
    return scale if scale is not None else solve_path_scale(name, layouts=500)


def obstacle_surface_distance(points: np.ndarray, obstacles: list[tuple[Shape, np.ndarray, float]]) -> np.ndarray:
    """Distance from each point [N, 3] to the nearest obstacle surface (``Shape.distance``), inf without obstacles."""
    nearest = np.full(len(points), np.inf)
    for shape, centre, yaw in obstacles:
        nearest = np.minimum(nearest, shape.distance(geometry.to_local(points, centre, yaw)))
    return nearest


def detect_crashes(positions: np.ndarray, active: np.ndarray, scene: Scene, config: SimConfig) -> list[str]:
    """Per UAV: '' if safe, else the crash kind (obstacle, uav, floor, out_of_volume)."""
    radius = config.collision_radius
    result = [""] * len(positions)
    near_obstacle = np.zeros(len(positions), bool)
    if len(scene.obstacle_positions):
        centre_distance = np.linalg.norm(positions[:, None] - scene.obstacle_positions[None], axis=-1)
        for j, (shape, centre, yaw) in enumerate(scene.obstacles(config)):
            close = np.flatnonzero(centre_distance[:, j] < shape.bounding_radius + radius)
            if len(close):
                hit = shape.distance(geometry.to_local(positions[close], centre, yaw)) < radius
                near_obstacle[close[hit]] = True
    distances = geometry.pairwise_distances(np.where(active[:, None], positions,
                                                     1e9 * np.arange(1, len(positions) + 1)[:, None]))
    near_uav = (distances < 2 * radius).any(axis=1)
    half_x = config.arena[0] / 2 + config.volume_margin
    half_y = config.arena[1] / 2 + config.volume_margin
    outside = ((np.abs(positions[:, 0]) > half_x) | (np.abs(positions[:, 1]) > half_y)
               | (positions[:, 2] > config.flight_band[1] + config.volume_margin))
    floor = positions[:, 2] < radius
    for i in np.flatnonzero(active):
        for kind, hit in zip(CRASHES, (near_obstacle, near_uav, floor, outside)):
            if hit[i]:
                result[i] = kind
                break
    return result


def step_reward(previous_distance: np.ndarray, distance: np.ndarray, arrived: np.ndarray, crashed: np.ndarray,
                d_min: np.ndarray, config: SimConfig) -> np.ndarray:
    """r = r_g + r_c (paper 3.2.4, authors' constants in the config)."""
    r_goal = np.where(arrived, config.arrival_reward, config.goal_weight * (previous_distance - distance))
    r_collision = np.where(crashed, config.collision_penalty,
                           -config.avoid_weight * np.maximum(config.safe_distance - d_min, 0.0))
    return (r_goal + r_collision).astype(np.float32)
