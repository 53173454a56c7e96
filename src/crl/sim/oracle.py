"""The oracle: a privileged planner that sees the world's true state, the study's ceiling and imitation's teacher.

Each control step it scores a fixed set of candidate actions per UAV by rolling a lagged kinematic model of the
quadrotor forward over a short horizon, against the obstacles' true shapes and poses (``Shape.distance``, the
simulator's crash test), the other UAVs at constant velocity, the floor and the volume. A candidate that comes
within the crash radius (plus a small margin for the model's error) is ruled out; among the rest the cheapest
is the one whose end, looked a metre further along its heading, lies shortest around the obstacles from the goal
(a geodesic distance field per UAV, computed once per episode on a 2-D grid), with a price on passing close.
A Euclidean cost-to-go instead parks UAVs in front of obstacles between them and their goals. It needs no
depth image, so it renders nothing of its own; the rollouts are vectorised over UAVs x candidates x points.
"""

from __future__ import annotations

import numba
import numpy as np

from crl.config import SimConfig
from crl.sim import geometry
from crl.sim.shapes import Shape

FORWARD_LEVELS = (-1.0, -0.5, 0.0, 0.5, 1.0)
"""Forward actions tried (-1: hover, 1: full speed)."""
YAW_LEVELS = (-1.0, -0.4, 0.0, 0.4, 1.0)
VERTICAL_LEVELS = ("seek", -1.0, 1.0)
"""Vertical actions tried: towards the goal's height, full down, full up."""


def candidate_actions() -> np.ndarray:
    """[K, 3] actions in [-1, 1]; the vertical column holds NaN where it follows the goal ('seek')."""
    grid = [(f, v, y) for v in VERTICAL_LEVELS for f in FORWARD_LEVELS for y in YAW_LEVELS]
    return np.array([[f, np.nan if v == "seek" else v, y] for f, v, y in grid])


def rollout_positions(position: np.ndarray, heading_velocity: np.ndarray, yaw: np.ndarray, command: np.ndarray,
                      dt: float, points: int, lag: float) -> tuple[np.ndarray, np.ndarray]:
    """Positions [N, K, T, 3] and yaws [N, K] after holding ``command`` [N, K, 3] (m/s, m/s, rad/s) for ``points``
    steps of ``dt``: the heading-frame velocity [N, 3] follows the command through two first-order lags of time
    constant ``lag`` each (the quadrotor tilts before it speeds up, so one lag runs ahead of it early on)."""
    n, k = command.shape[:2]
    target = np.stack([command[..., 0], np.zeros((n, k)), command[..., 1]], -1)  # no sideways velocity commanded
    velocity = np.broadcast_to(heading_velocity[:, None], (n, k, 3)).copy()
    setpoint = velocity.copy()
    heading = np.broadcast_to(yaw[:, None], (n, k)).copy()
    current = np.broadcast_to(position[:, None], (n, k, 3)).copy()
    blend = 1.0 - np.exp(-dt / max(lag, 1e-6))
    out = np.empty((n, k, points, 3))
    for t in range(points):
        setpoint += blend * (target - setpoint)
        velocity += blend * (setpoint - velocity)
        heading += command[..., 2] * dt
        cos, sin = np.cos(heading), np.sin(heading)
        current[..., 0] += (cos * velocity[..., 0] - sin * velocity[..., 1]) * dt
        current[..., 1] += (sin * velocity[..., 0] + cos * velocity[..., 1]) * dt
        current[..., 2] += velocity[..., 2] * dt
        out[:, :, t] = current
    return out, heading


def plan_costs(paths: np.ndarray, end_yaw: np.ndarray, goals: np.ndarray, clearance: np.ndarray, cost_to_go,
               dt: float, crash_distance: float, arrival_radius: float, safe_distance: float,
               look_ahead: float) -> np.ndarray:
    """Cost [N, K] of each candidate path [N, K, T, 3] given its ``clearance`` [N, K, T] to anything it could hit.

    Crashes (clearance below ``crash_distance``) cost most, the earlier the more; paths that arrive cost least,
    the sooner the better; the rest cost ``cost_to_go(uav, points [N, K, 3])`` at their end moved ``look_ahead``
    along their heading (so facing the way round counts), plus the mean shortfall below ``safe_distance``."""
    points = paths.shape[2]
    goal_distance = np.linalg.norm(goals[:, None, None] - paths, axis=-1)  # [N, K, T]
    crashed = clearance < crash_distance
    first_crash = np.where(crashed.any(-1), crashed.argmax(-1), points)
    arrived = goal_distance < arrival_radius
    first_arrival = np.where(arrived.any(-1), arrived.argmax(-1), points)
    arrives_safely = first_arrival < first_crash
    ahead = paths[:, :, -1].copy()
    ahead[..., 0] += look_ahead * np.cos(end_yaw)
    ahead[..., 1] += look_ahead * np.sin(end_yaw)
    closeness = np.clip(safe_distance - clearance, 0.0, safe_distance).mean(-1)
    cost = cost_to_go(ahead) + 4.0 * closeness
    cost = np.where(arrives_safely, -100.0 + first_arrival * dt, cost)
    return np.where(~arrives_safely & (first_crash < points), 1000.0 + (points - first_crash), cost)


@numba.njit(cache=True)
def geodesic_field(step_cost: np.ndarray, goal_row: int, goal_col: int, cell: float) -> np.ndarray:  # pragma: no cover
    """Shortest 8-connected path length from every cell of a 2-D grid to the goal cell, each move priced at its
    length times the mean ``step_cost`` of the two cells it joins: Gauss-Seidel sweeps in the four diagonal
    orders until nothing changes (a handful on an arena's grid)."""
    rows, cols = step_cost.shape
    field = np.full((rows, cols), np.inf)
    field[goal_row, goal_col] = 0.0
    diagonal = np.sqrt(2.0) * cell
    changed = True
    while changed:
        changed = False
        for order in range(4):
            for a in range(rows):
                i = a if order % 2 == 0 else rows - 1 - a
                for b in range(cols):
                    j = b if order < 2 else cols - 1 - b
                    best = field[i, j]
                    for di in range(-1, 2):
                        for dj in range(-1, 2):
                            ni, nj = i + di, j + dj
                            if (di == 0 and dj == 0) or ni < 0 or nj < 0 or ni >= rows or nj >= cols:
                                continue
                            length = diagonal if di != 0 and dj != 0 else cell
                            value = field[ni, nj] + length * 0.5 * (step_cost[i, j] + step_cost[ni, nj])
                            if value < best - 1e-9:
                                best = value
                    if best < field[i, j]:
                        field[i, j] = best
                        changed = True
    return field


class CostToGo:
    """Per UAV, the length of the shortest way to its goal around the obstacles (grown by ``inflate``) on a grid
    over the arena and its margin, plus the height still to climb or sink; looked up bilinearly."""

    blocked_cost = 25.0  # price per metre inside a grown obstacle: finite, so a UAV started in one finds its way out

    def __init__(self, goals: np.ndarray, obstacles, config: SimConfig, inflate: float, cell: float = 0.25):
        half = np.array([config.arena[0] / 2 + config.volume_margin, config.arena[1] / 2 + config.volume_margin])
        self.origin, self.cell = -half, cell
        shape = np.ceil(2 * half / cell).astype(int) + 1
        xs, ys = (self.origin[a] + cell * np.arange(shape[a]) for a in range(2))
        grid = np.stack(np.meshgrid(xs, ys, indexing="ij"), -1).reshape(-1, 2)
        step_cost = np.ones(len(grid))
        for shape_, centre, yaw in obstacles:
            heights = centre[2] + shape_.size * np.array([-0.5, 0.0, 0.5])  # an obstacle blocks its whole height
            for z in heights:
                points = np.column_stack([grid, np.full(len(grid), z)])
                inside = shape_.distance(geometry.to_local(points, centre, yaw)) < inflate
                step_cost[inside] = self.blocked_cost
        self.grid_shape = tuple(int(a) for a in shape)
        step_cost = step_cost.reshape(self.grid_shape)
        self.goals = goals
        self.fields = np.stack([geodesic_field(step_cost, *self._cell_of(goal[:2]), cell) for goal in goals])

    def _cell_of(self, xy: np.ndarray) -> tuple[int, int]:
        index = np.clip(np.round((xy - self.origin) / self.cell).astype(int), 0, np.array(self.grid_shape) - 1)
        return int(index[0]), int(index[1])

    def __call__(self, points: np.ndarray, uavs: np.ndarray) -> np.ndarray:
        """Cost [n, K] of points [n, K, 3] (row i on the field of UAV ``uavs[i]``)."""
        rows, cols = self.fields.shape[1:]
        scaled = (points[..., :2] - self.origin) / self.cell
        low = np.floor(scaled).astype(int)
        i0, j0 = np.clip(low[..., 0], 0, rows - 2), np.clip(low[..., 1], 0, cols - 2)
        fx = np.clip(scaled[..., 0] - i0, 0.0, 1.0)
        fy = np.clip(scaled[..., 1] - j0, 0.0, 1.0)
        uav = np.asarray(uavs)[:, None]
        f = self.fields
        value = ((1 - fx) * (1 - fy) * f[uav, i0, j0] + fx * (1 - fy) * f[uav, i0 + 1, j0]
                 + (1 - fx) * fy * f[uav, i0, j0 + 1] + fx * fy * f[uav, i0 + 1, j0 + 1])
        return value + np.abs(self.goals[uavs, None, 2] - points[..., 2])


def surface_clearance(points: np.ndarray, obstacles: list[tuple[Shape, np.ndarray, float]],
                      cutoff: float) -> np.ndarray:
    """Distance from each point [P, 3] to the nearest obstacle surface, exact (``Shape.distance``, the simulator's
    crash test) within ``cutoff`` of an obstacle's bounding sphere and a lower bound beyond it, where no cost of
    the planner depends on it; inf without obstacles."""
    nearest = np.full(len(points), np.inf)
    for shape, centre, yaw in obstacles:
        bound = np.sqrt(((points - centre) ** 2).sum(-1)) - shape.bounding_radius
        near = np.flatnonzero(bound < cutoff)
        if len(near):
            bound[near] = shape.distance(geometry.to_local(points[near], centre, yaw))
        nearest = np.minimum(nearest, bound)
    return nearest


class OraclePolicy:
    """Sampling planner on the true state (``bind(env)`` before each episode); acts for every UAV at once."""

    name = "oracle"
    needs_world = True
    horizon_s = 2.4  # s looked ahead
    points_per_step = 2  # positions checked per 0.2 s control step
    lag = 0.3  # s per stage: the quadrotor's velocity response, fitted to ``QuadrotorDynamics`` (tests/test_oracle.py)
    margin = 0.2  # m added to the crash radius against the model's error
    safe_distance = 1.0  # m of clearance below which a path costs more
    inflate = 0.6  # m the cost-to-go grid grows obstacles by
    look_ahead = 1.0  # m along the final heading where the cost-to-go is read

    def __init__(self, config: SimConfig, seed: int = 0):
        self.config = config
        self.actions = candidate_actions()
        self.env = None
        self.cost_to_go: CostToGo | None = None

    def bind(self, env) -> None:
        """The env whose true state the next ``act`` calls plan on (its cost-to-go built once per episode)."""
        self.env = env
        self.cost_to_go = CostToGo(env.scene.goals, env.scene.obstacles(self.config), self.config, self.inflate)

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        if self.env is None:
            raise RuntimeError("the oracle plans on the world's state: bind(env) it before it acts")
        return self.plan(self.env)

    def plan(self, env) -> np.ndarray:
        """Actions [N, 3] for every UAV of ``env`` now (UAVs out of the episode get zeros, unused)."""
        cfg = self.config
        state, scene = env.state, env.scene
        flying = np.flatnonzero(env.active)
        out = np.zeros((len(state.position), 3), np.float32)
        if not len(flying):
            return out
        n, k = len(flying), len(self.actions)
        position, yaw = state.position[flying], state.euler[flying, 2]
        actions = np.broadcast_to(self.actions, (n, k, 3)).copy()
        rise = np.clip((scene.goals[flying, 2] - position[:, 2]) / max(cfg.max_vertical_speed, 1e-6) * 0.5, -1, 1)
        actions[..., 1] = np.where(np.isnan(actions[..., 1]), rise[:, None], actions[..., 1])
        command = np.stack([(actions[..., 0] + 1) / 2 * cfg.max_forward_speed, actions[..., 1] * cfg.max_vertical_speed,
                            actions[..., 2] * cfg.max_yaw_rate], -1)
        dt = dt_of(cfg, self.points_per_step)
        points = max(1, round(self.horizon_s / dt))
        heading_velocity = geometry.world_to_heading(state.velocity[flying], yaw)
        paths, end_yaw = rollout_positions(position, heading_velocity, yaw, command, dt, points, self.lag)
        cost = plan_costs(paths, end_yaw, scene.goals[flying], self.clearance(paths, flying, env),
                          lambda ahead: self.cost_to_go(ahead, flying), dt, cfg.collision_radius + self.margin,
                          cfg.arrival_radius, self.safe_distance, self.look_ahead)
        out[flying] = actions[np.arange(n), cost.argmin(1)]
        return out

    def clearance(self, paths: np.ndarray, flying: np.ndarray, env) -> np.ndarray:
        """Distance [n, K, T] from each point of the flying UAVs' paths to the nearest obstacle surface, other
        flying UAV (at constant velocity, less one more crash radius), the floor or the volume's walls and ceiling.
        Only obstacles and UAVs a path can reach within the horizon are measured."""
        cfg, scene, state = self.config, env.scene, env.state
        n, k, t = paths.shape[:3]
        reach = 1.3 * self.horizon_s * cfg.max_forward_speed + self.safe_distance + self.margin
        half_x, half_y = cfg.arena[0] / 2 + cfg.volume_margin, cfg.arena[1] / 2 + cfg.volume_margin
        nearest = np.minimum.reduce([half_x - np.abs(paths[..., 0]), half_y - np.abs(paths[..., 1]),
                                     cfg.flight_band[1] + cfg.volume_margin - paths[..., 2], paths[..., 2]])
        position = state.position[flying]
        for obstacle in scene.obstacles(cfg):
            shape, centre = obstacle[0], obstacle[1]
            near = np.flatnonzero(np.linalg.norm(position - centre, axis=1) < shape.bounding_radius + reach)
            if len(near):
                distance = surface_clearance(paths[near].reshape(-1, 3), [obstacle], self.safe_distance + self.margin)
                nearest[near] = np.minimum(nearest[near], distance.reshape(len(near), k, t))
        if n > 1:
            mine, theirs = np.nonzero(np.triu(geometry.pairwise_distances(position) < 2 * reach, 1))
            mine, theirs = np.concatenate([mine, theirs]), np.concatenate([theirs, mine])
            if len(mine):
                times = (np.arange(t) + 1) * dt_of(cfg, self.points_per_step)
                predicted = position[theirs, None] + state.velocity[flying][theirs, None] * times[:, None]  # [P, T, 3]
                gaps = np.sqrt(((paths[mine] - predicted[:, None]) ** 2).sum(-1)) - cfg.collision_radius
                for i in np.unique(mine):
                    nearest[i] = np.minimum(nearest[i], gaps[mine == i].min(0))
        return nearest


def dt_of(config: SimConfig, points_per_step: int) -> float:
    """Seconds between two checked points of a path."""
    return config.control_period / points_per_step
