"""Physical checks of the simulator: camera readings, flight, crashes, intervention, seeding."""

import numpy as np
import pytest

from crl.config import SimConfig
from crl.sim import MultiUAVEnv
from crl.sim.builtin_policies import ScriptedPolicy
from crl.sim.weather import WEATHERS
from crl.sim.world import Scene

CAMERA_AHEAD = 0.2413 / 2 + 0.01  # the camera sits at the nose


def one_uav_scene(obstacles=(), shapes=None, start=(0.0, 0.0, 2.0), goal=(10.0, 5.0, 2.0), yaw=0.0):
    obstacles = np.array(obstacles, dtype=float).reshape(-1, 3)
    return Scene(starts=np.array([start]), goals=np.array([goal]), start_yaws=np.array([yaw]),
                 obstacle_positions=obstacles, obstacle_yaws=np.zeros(len(obstacles)),
                 obstacle_shapes=shapes or ["cube"] * len(obstacles))


def make_env(**options):
    options = {"num_uavs": 1, "num_obstacles": 0, **options}
    return MultiUAVEnv(SimConfig(**options))


@pytest.mark.parametrize("distance", [2.0, 6.0])
def test_cube_straight_ahead_reads_distance_minus_half_side(distance):
    with make_env(num_obstacles=1) as env:
        obs = env.reset(scene=one_uav_scene([(CAMERA_AHEAD + distance, 0, 2.0)]))
        frame = obs["depth"][0, -1]
        h, w = frame.shape
        centre = frame[h // 2 - 1: h // 2 + 1, w // 2 - 1: w // 2 + 1].mean()
        assert centre == pytest.approx(distance - 0.5, rel=0.02)


def test_empty_sky_reads_the_far_limit_and_the_ground_is_below():
    with make_env() as env:
        frame = env.reset(scene=one_uav_scene())["depth"][0, -1]
        assert (frame[:10] == 20.0).all()
        bottom = frame[-1, frame.shape[1] // 2]  # 45 degrees down from 2 m: 2 * sqrt(2) along the ray
        assert bottom == pytest.approx(2 * np.sqrt(2), rel=0.05)


def test_forward_velocity_command_is_tracked_within_ten_percent_after_two_seconds():
    with make_env() as env:
        obs = env.reset(scene=one_uav_scene(goal=(15.0, 0, 2.0)))
        speeds = []
        for _ in range(20):  # 4 s; action 0 -> 1 m/s forward
            obs, *_ = env.step(np.array([[0.0, 0.0, 0.0]]))
            speeds.append(obs["velocity"][0, 0])
        assert np.all(np.abs(np.array(speeds[10:]) - 1.0) <= 0.1)
        assert abs(env.pose()[0, 2] - 2.0) < 0.05  # holds altitude


def test_yaw_rate_command_turns_the_heading():
    with make_env() as env:
        env.reset(scene=one_uav_scene())
        for _ in range(10):  # 2 s at +0.5 rad/s
            env.step(np.array([[-1.0, 0.0, 1.0]]))
        assert env.pose()[0, 5] == pytest.approx(1.0, abs=0.15)


def test_the_camera_tilts_with_the_body():
    with make_env() as env:
        env.reset(scene=one_uav_scene())
        level = env.render_variants(["none"])[0, 0]
        env.step(np.array([[1.0, 0.0, 0.0]]))  # accelerating pitches the nose down
        assert env.pose()[0, 4] > 0.05
        tilted = env.render_variants(["none"])[0, 0]
        assert (tilted < 20).mean() > (level < 20).mean()  # more ground in view


@pytest.mark.parametrize("kind, scene, action", [
    ("obstacle", one_uav_scene([(CAMERA_AHEAD + 1.2, 0, 2.0)]), [1.0, 0, 0]),
    ("floor", one_uav_scene(start=(0, 0, 0.3)), [-1.0, -1.0, 0]),
    ("out_of_volume", one_uav_scene(start=(9.5, 0, 2.0)), [1.0, 0, 0]),
])
def test_each_crash_kind_is_detected(kind, scene, action):
    with make_env(num_obstacles=len(scene.obstacle_shapes)) as env:
        env.reset(scene=scene)
        for _ in range(20):
            _, reward, terminated, _, info = env.step(np.array([action]))
            if terminated[0]:
                break
        assert info["outcome"][0] == kind and reward[0] < -9 and not info["active"][0]


def test_uav_uav_collision_is_detected_and_arrival_rewarded():
    scene = Scene(starts=np.array([[0.0, 0, 2], [2.0, 0, 2]]), goals=np.array([[6.0, 6, 2], [-6.0, 6, 2]]),
                  start_yaws=np.array([0.0, np.pi]), obstacle_positions=np.zeros((0, 3)),
                  obstacle_yaws=np.zeros(0), obstacle_shapes=[])
    with make_env(num_uavs=2) as env:
        env.reset(scene=scene)
        for _ in range(10):
            _, _, terminated, _, info = env.step(np.array([[0.0, 0, 0], [0.0, 0, 0]]))
            if terminated.any():
                break
        assert info["outcome"] == ["uav", "uav"]
    with make_env() as env:
        env.reset(scene=one_uav_scene(goal=(1.5, 0, 2.0)))
        for _ in range(20):
            _, reward, terminated, _, info = env.step(np.array([[0.0, 0, 0]]))
            if terminated[0]:
                break
        assert info["outcome"][0] == "arrived" and reward[0] > 40
        record = env.records()[0]
        assert record["path_length"] >= 1.0 and record["flight_time"] > 0.5


def test_time_limit_truncates():
    with make_env(max_steps=3) as env:
        env.reset(scene=one_uav_scene())
        for _ in range(3):
            _, _, terminated, truncated, info = env.step(np.array([[-1.0, 0, 0]]))
        assert truncated[0] and not terminated[0] and info["outcome"][0] == "timeout"


@pytest.mark.parametrize("weather", ["clear", "rain", "fog"])
def test_variants_differ_only_where_obstacles_project(weather):
    with make_env(num_uavs=4, num_obstacles=4, image_size=48, weather=weather, weather_intensity=0.8) as env:
        env.reset(seed=11)
        cube, sphere, empty = env.render_variants(["cube", "sphere", "none"])
        obstacle_pixels = (cube != empty) | (sphere != empty)
        assert obstacle_pixels.any()
        assert not ((cube != sphere) & ~obstacle_pixels).any()
        assert (cube != sphere).any()


def test_render_variants_has_no_side_effect_on_the_next_step():
    runs = []
    for intervene in (False, True):
        with make_env(num_uavs=3, num_obstacles=3, image_size=32, weather="rain") as env:
            obs = env.reset(seed=5)
            policy = ScriptedPolicy(env.config)
            trace = []
            for _ in range(4):
                if intervene:
                    env.render_variants(["sphere", "none", "triangle"])
                obs, reward, *_ = env.step(policy.act(obs))
                trace.append((obs["depth"].copy(), obs["velocity"].copy(), reward.copy(), env.pose()))
            runs.append(trace)
    for a, b in zip(*runs):
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x, y)


def test_flown_variant_equals_the_observation():
    with make_env(num_uavs=2, num_obstacles=2, image_size=32, weather="snow") as env:
        obs = env.reset(seed=2)
        np.testing.assert_array_equal(env.render_variants(["cube"])[0], obs["depth"][:, -1])


def test_same_seed_gives_identical_episodes():
    def episode():
        with make_env(num_uavs=3, num_obstacles=3, image_size=32, weather="dust") as env:
            obs = env.reset(seed=21)
            policy = ScriptedPolicy(env.config)
            frames = [obs["depth"]]
            for _ in range(6):
                obs, *_ = env.step(policy.act(obs))
                frames.append(obs["depth"])
            return np.stack(frames), env.pose()

    (a, pa), (b, pb) = episode(), episode()
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(pa, pb)


def test_mixed_scenes_use_unseen_shapes_and_stacks_start_repeated():
    with make_env(num_uavs=2, num_obstacles=4, shape="mixed", image_size=32) as env:
        obs = env.reset(seed=3)
        assert set(env.scene.obstacle_shapes) <= {"triangle", "cylinder", "pentahedron", "cuboid"}
        assert all((obs["depth"][:, k] == obs["depth"][:, 0]).all() for k in range(4))


def test_every_weather_renders():
    for weather in WEATHERS:
        with make_env(image_size=32, weather=weather) as env:
            obs = env.reset(seed=1)
            assert obs["depth"].min() >= 0.2 and obs["depth"].max() <= 20.0
