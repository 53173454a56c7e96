"""The oracle (privileged planner): its model of the quadrotor, its cost-to-go, and that it flies safely."""

import dataclasses

import numpy as np

from crl.config import SimConfig
from crl.config.worlds import world_config
from crl.evaluate.flying import fly_episode
from crl.sim import MultiUAVEnv
from crl.sim.builtin_policies import builtin_policy
from crl.sim.dynamics import QuadrotorDynamics, UAVState
from crl.sim.oracle import CostToGo, OraclePolicy, geodesic_field, rollout_positions
from crl.sim.world import Scene, obstacle_surface_distance


def test_the_lag_model_follows_the_quadrotor_within_a_third_of_a_metre_over_the_horizon():
    cfg = SimConfig()
    dynamics = QuadrotorDynamics(cfg)
    state = UAVState(np.array([[0.0, 0.0, 5.0]]), np.zeros((1, 3)), np.zeros((1, 3)))
    flown = []
    for _ in range(12):  # 2.4 s at full forward speed and a slow turn
        dynamics.advance(state, np.array([[2.0, 0.0, 0.3]]), 1 / 240, 48, np.ones(1, bool))
        flown.append(state.position[0].copy())
    model, _ = rollout_positions(np.array([[0.0, 0.0, 5.0]]), np.zeros((1, 3)), np.zeros(1),
                                 np.array([[[2.0, 0.0, 0.3]]]), 0.1, 24, OraclePolicy.lag)
    error = np.linalg.norm(model[0, 0, 1::2] - np.array(flown), axis=1)
    assert error.max() < 0.35
    assert error[:5].max() < 0.25  # the first second, where replanning at 5 Hz leans on it most


def test_the_geodesic_field_goes_round_a_wall():
    cost = np.ones((9, 9))
    cost[4, :8] = 1000.0  # a wall with a gap at the last column
    field = geodesic_field(cost, 8, 0, 1.0)
    assert field[8, 0] == 0.0
    assert field[0, 0] > 14  # round the gap, not the 8 straight through the wall
    assert field[0, 0] < 20


def test_cost_to_go_is_lower_on_the_way_round_than_behind_the_obstacle():
    cfg = SimConfig(num_uavs=1, num_obstacles=1, obstacle_size=2.0)
    scene = Scene(starts=np.array([[-5.0, 0, 5]]), goals=np.array([[5.0, 0, 5]]), start_yaws=np.zeros(1),
                  obstacle_positions=np.array([[0.0, 0, 5]]), obstacle_yaws=np.zeros(1), obstacle_shapes=["cube"])
    cost = CostToGo(scene.goals, scene.obstacles(cfg), cfg, inflate=0.6)
    points = np.array([[[-0.5, 0.0, 5.0], [-0.5, 2.5, 5.0]]])  # behind the obstacle's face, beside it
    behind, beside = cost(points, np.array([0]))[0]
    assert beside < behind


def test_the_oracle_never_crashes_where_a_collision_free_flight_exists():
    cfg = SimConfig(num_uavs=2, num_obstacles=1, obstacle_size=2.0, image_size=16, max_steps=60)
    # Two UAVs crossing paths, a cube on the straight line of the first.
    scene = Scene(starts=np.array([[-5.0, 0, 5], [0.0, -5, 5]]), goals=np.array([[5.0, 0, 5], [0.0, 5, 5]]),
                  start_yaws=np.array([0.0, np.pi / 2]), obstacle_positions=np.array([[-1.5, 0, 5]]),
                  obstacle_yaws=np.array([0.3]), obstacle_shapes=["cube"])
    oracle = builtin_policy("oracle", cfg)
    with MultiUAVEnv(cfg) as env:
        obs = env.reset(seed=0, scene=scene)
        oracle.bind(env)
        closest = np.inf
        while env.active.any():
            obs, *_ = env.step(oracle.act(obs))
            flying = env.active
            if flying.any():
                closest = min(closest,
                              obstacle_surface_distance(env.state.position[flying], scene.obstacles(cfg)).min())
        assert env.outcomes == ["arrived", "arrived"]
        assert closest > cfg.collision_radius


def test_the_oracle_beats_the_seeker_on_cube():
    cfg = dataclasses.replace(world_config("study"), image_size=16, num_uavs=4)
    rates = {}
    with MultiUAVEnv(cfg) as env:
        for name in ("oracle", "seeker"):
            policy = builtin_policy(name, cfg)
            outcomes = [r["outcome"] for k in range(2) for r in fly_episode(env, policy, 100 + k)[0]]
            rates[name] = np.mean([o == "arrived" for o in outcomes])
    assert rates["oracle"] >= 0.75
    assert rates["oracle"] > rates["seeker"] + 0.25
