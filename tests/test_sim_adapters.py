"""The Gymnasium and PettingZoo adapters as RL libraries use them: registry, render, success, state,
black death, Box observations, SuperSuit and Stable-Baselines3."""

import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test

import crl.sim
from crl.config import SimConfig
from crl.sim import MULTI_UAV_ID, SINGLE_UAV_ID, parallel_env
from crl.sim.builtin_policies import ScriptedPolicy

SMALL = {"num_uavs": 3, "num_obstacles": 2, "image_size": 32, "max_steps": 10}
FLEET = {"num_uavs": 8, "num_obstacles": 4, "image_size": 16, "max_steps": 60, "dynamics": "kinematic"}
FLEET_SEED = 1
"""Under the scripted policy the 8 UAVs of this episode end at steps 6 to 45 (one hits an obstacle)."""


def test_ids_are_registered_with_the_time_limit():
    for env_id in (SINGLE_UAV_ID, MULTI_UAV_ID):
        assert gymnasium.spec(env_id).max_episode_steps == SimConfig().max_steps
    crl.sim.registration.register()  # idempotent


def test_make_passes_check_env_without_warnings_and_renders_rgb():
    env = gymnasium.make(SINGLE_UAV_ID, render_mode="rgb_array", **SMALL)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any checker warning fails the test
        check_env(env.unwrapped)  # gymnasium's checker wants the env under make's wrappers
    env.reset(seed=0)
    image = env.render()
    assert image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3 and image.std() > 0
    env.close()


def test_is_success_ends_each_episode():
    env = gymnasium.make(SINGLE_UAV_ID, **{**SMALL, "dynamics": "kinematic"})
    env.reset(seed=0)
    done, info, steps = False, {}, 0
    while not done:
        _, _, terminated, truncated, info = env.step(np.array([1.0, 0.0, 0.0], np.float32))
        assert ("is_success" in info) == (terminated or truncated)
        done, steps = terminated or truncated, steps + 1
    assert info["is_success"] == (info["outcome"] == "arrived") and steps <= SMALL["max_steps"]
    env.close()


@pytest.mark.slow
def test_record_video_writes_an_mp4(tmp_path):
    pytest.importorskip("moviepy")
    env = gymnasium.make(SINGLE_UAV_ID, render_mode="rgb_array", **{**SMALL, "num_uavs": 2, "max_steps": 4})
    env = gymnasium.wrappers.RecordVideo(env, str(tmp_path / "videos"), episode_trigger=lambda episode: True)
    env.reset(seed=0)
    done = False
    while not done:
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        done = terminated or truncated
    env.close()
    videos = list((tmp_path / "videos").glob("*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 1000


@pytest.mark.parametrize("observation", ["dict", "box"])
def test_every_adapter_has_one_observation_space(observation):
    """So a model trained on the single-UAV env loads on the fleet (SB3 compares bounds and dtypes too)."""
    single = gymnasium.make(SINGLE_UAV_ID, observation=observation, **SMALL)
    fleet = parallel_env(black_death=True, observation=observation, **SMALL)
    vector = gymnasium.make_vec(MULTI_UAV_ID, observation=observation, **SMALL)
    assert single.observation_space == fleet.observation_space("uav_1") == vector.single_observation_space
    assert parallel_env(observation=observation, **SMALL).observation_space("uav_0") == single.observation_space
    for env in (single, fleet, vector):
        env.close()


def test_a_time_limit_cut_ends_as_a_timeout():
    """``max_episode_steps`` below the env's own ``max_steps``: the TimeLimit cut is a failed episode for SB3."""
    env = gymnasium.make(SINGLE_UAV_ID, max_episode_steps=3, **{**SMALL, "dynamics": "kinematic"})
    env.reset(seed=0)
    for step in range(3):
        _, _, terminated, truncated, info = env.step(np.zeros(3, np.float32))  # hover: nothing ends on its own
        assert truncated == (step == 2) and not terminated
    assert info == {"outcome": "timeout", "is_success": False, "TimeLimit.truncated": True}
    assert gymnasium.make(env.spec).spec.max_episode_steps == 3  # the spec rebuilds the same wrappers
    env.close()


def test_box_observation_is_the_flattened_dict():
    boxed = gymnasium.make(SINGLE_UAV_ID, observation="box", **SMALL)
    plain = gymnasium.make(SINGLE_UAV_ID, **SMALL)
    flat, _ = boxed.reset(seed=3)
    obs, _ = plain.reset(seed=3)
    assert boxed.observation_space.contains(flat)
    np.testing.assert_array_equal(flat, np.concatenate([obs["depth"].ravel(), obs["goal"], obs["velocity"]]))
    boxed.close()
    plain.close()


@pytest.mark.parametrize("options", [{"black_death": True, "observation": "box"}, {"render_mode": "rgb_array"}])
def test_parallel_options_pass_the_api_test(options):
    env = parallel_env(**options, **SMALL)
    parallel_api_test(env, num_cycles=30)
    env.close()


def test_state_is_the_global_world():
    env = parallel_env(**SMALL)
    env.reset(seed=0)
    state = env.state()
    assert env.state_space.contains(state)
    per_uav = state[:13 * SMALL["num_uavs"]].reshape(SMALL["num_uavs"], 13)
    np.testing.assert_allclose(per_uav[:, :3], env.env.state.position, atol=1e-5)
    np.testing.assert_allclose(per_uav[:, 9:12], env.env.scene.goals - env.env.state.position, atol=1e-5)
    np.testing.assert_allclose(state[13 * SMALL["num_uavs"]:].reshape(-1, 3), env.env.scene.obstacle_positions,
                               atol=1e-5)
    env.close()


def fly_fleet_through_supersuit():
    """One FLEET episode through SuperSuit's vector conversion; per step the flying masks and its output."""
    import supersuit

    env = parallel_env(black_death=True, observation="box", **FLEET)
    vector = supersuit.pettingzoo_env_to_vec_env_v1(env)
    vector.reset(seed=FLEET_SEED)
    policy = ScriptedPolicy(env.config)
    steps = []
    while True:
        flying = env.env.active.copy()
        obs_before = env.env._observation()
        _, rewards, terminated, truncated, infos = vector.step(policy.act(obs_before))
        terminated, truncated = terminated.astype(bool), truncated.astype(bool)  # SuperSuit gives uint8
        steps.append((flying, env.env.active.copy(), rewards, terminated, truncated, infos))
        if terminated.any() or truncated.any():
            return steps


def test_supersuit_keeps_finished_uavs_until_the_episode_ends():
    steps = fly_fleet_through_supersuit()
    last = len(steps) - 1  # the vector env resets the world inside the last step
    finished_at = [next((t for t, s in enumerate(steps[:-1]) if not s[1][i]), last) for i in range(FLEET["num_uavs"])]
    assert len(set(finished_at)) > 3, finished_at  # UAVs leave at different steps
    for flying, _, rewards, terminated, truncated, _ in steps[:-1]:
        assert not terminated.any() and not truncated.any()  # nobody is done before everyone is
        assert np.all(rewards[~flying] == 0.0)
    *_, terminated, truncated, infos = steps[-1]
    assert np.all(terminated | truncated)
    outcomes = [info["outcome"] for info in infos]
    assert [info["is_success"] for info in infos] == [o == "arrived" for o in outcomes]
    assert "arrived" in outcomes and len(set(outcomes)) > 1


def test_black_death_observation_is_zero_after_a_uav_finishes():
    env = parallel_env(black_death=True, **FLEET)
    env.reset(seed=FLEET_SEED)
    policy = ScriptedPolicy(env.config)
    empty_steps = 0
    while env.agents:
        was_flying = env.env.active.copy()
        actions = policy.act(env.env._observation())
        obs, rewards, *_ = env.step({a: actions[i] for i, a in enumerate(env.possible_agents)})
        assert env.agents in ([], env.possible_agents)
        for i, agent in enumerate(env.possible_agents):
            if not env.env.active[i]:
                assert not any(value.any() for value in obs[agent].values())
                empty_steps += 1
            if not was_flying[i]:
                assert rewards[agent] == 0.0
    assert empty_steps > 0
    env.close()


def test_vector_env_over_all_uavs_resets_in_the_same_step():
    env = gymnasium.make_vec(MULTI_UAV_ID, **{**FLEET, "max_steps": 5})
    obs, _ = env.reset(seed=0)
    assert env.num_envs == FLEET["num_uavs"] and obs["depth"].shape == (8, 4, 16, 16)
    for _ in range(5):
        obs, _, terminated, truncated, infos = env.step(env.action_space.sample())
    assert np.all(terminated | truncated) and "final_obs" in infos and env.unwrapped.parallel.agents
    env.close()


@pytest.mark.slow
def test_sb3_ppo_flies_all_eight_uavs_through_supersuit():
    """The paper's shared policy over every UAV, the standard SuperSuit route, with SB3's success rate,
    seeded by ``PPO(seed=...)`` and without SB3's render_mode warning."""
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO

    from crl.integrations.sb3 import supersuit_vec_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        venv = supersuit_vec_env(observation="box", **FLEET)  # monitored per UAV already
    model = PPO("MlpPolicy", venv, n_steps=32, batch_size=64, n_epochs=1, seed=0)
    model.learn(8 * 32 * 3)
    assert model.num_timesteps == 8 * 32 * 3
    assert len(model.ep_success_buffer) >= 8  # every UAV's episode ended with info["is_success"]
    lengths = [episode["l"] for episode in model.ep_info_buffer]  # rollout/ep_len_mean's source
    assert len(lengths) >= 8 and len(set(lengths)) > 1  # each UAV's own flight, not one world length
    venv.close()
