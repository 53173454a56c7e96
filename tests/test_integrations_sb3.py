"""Stable-Baselines3 with crl's encoder: the features extractor, the example script and `crl evaluate --policy sb3:`."""

import importlib.util
import json
import sys
from pathlib import Path

import gymnasium
import numpy as np
import pytest
import torch

pytest.importorskip("stable_baselines3")

from stable_baselines3 import SAC  # noqa: E402
from typer.testing import CliRunner  # noqa: E402

from crl.cli import app  # noqa: E402
from crl.errors import UserError  # noqa: E402
from crl.integrations.sb3 import EncoderFeaturesExtractor, load_sb3_policy  # noqa: E402
from crl.nets import load_encoder  # noqa: E402
from crl.sim import SINGLE_UAV_ID  # noqa: E402

SMOKE_SIM = {"num_uavs": 2, "num_obstacles": 2, "image_size": 32, "max_steps": 12}
EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "sb3_sac_single_uav.py"


def sac_on(encoder_path, frozen: bool):
    env = gymnasium.make(SINGLE_UAV_ID, **SMOKE_SIM, dynamics="kinematic")
    kwargs = {"features_extractor_class": EncoderFeaturesExtractor, "net_arch": [32, 32],
              "features_extractor_kwargs": {"encoder_path": str(encoder_path), "frozen": frozen}}
    return SAC("MultiInputPolicy", env, policy_kwargs=kwargs, buffer_size=200, learning_starts=8, batch_size=8,
               seed=0)


def encoder_weights(model):
    return {k: v.clone() for k, v in model.actor.features_extractor.encoder.state_dict().items()}


def test_extractor_gives_encoder_features_goal_and_velocity(smoke_encoder):
    model = sac_on(smoke_encoder, frozen=True)
    extractor = model.actor.features_extractor
    obs, _ = model.env.envs[0].reset(seed=0)
    batch = {key: torch.as_tensor(value[None]) for key, value in obs.items()}
    features = extractor(batch)
    assert features.shape == (1, 50 + 6) and extractor.features_dim == 56
    expected = load_encoder(smoke_encoder)(batch["depth"])
    torch.testing.assert_close(features[:, :50], expected)
    torch.testing.assert_close(features[:, 50:53], batch["goal"])


@pytest.mark.slow
@pytest.mark.parametrize("frozen", [True, False])
def test_frozen_encoder_keeps_its_weights_and_trainable_one_learns(smoke_encoder, frozen):
    model = sac_on(smoke_encoder, frozen)
    before = encoder_weights(model)
    model.learn(24)
    after = encoder_weights(model)
    unchanged = all(torch.equal(before[k], after[k]) for k in before)
    assert unchanged == frozen
    assert model.num_timesteps == 24


def test_a_mismatched_encoder_is_one_user_error(smoke_encoder):
    env = gymnasium.make(SINGLE_UAV_ID, **{**SMOKE_SIM, "image_size": 48})
    with pytest.raises(UserError, match="differs in image_size"):
        EncoderFeaturesExtractor(env.observation_space, encoder_path=str(smoke_encoder))


def load_example():
    spec = importlib.util.spec_from_file_location("sb3_sac_single_uav", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
def test_example_trains_sac_and_crl_evaluate_flies_it(smoke_encoder, tmp_path):
    example = load_example()  # in this process: a subprocess would pay SB3's and torch's imports again
    out = tmp_path / "sb3_sac"
    model_path = example.main(example.Args(encoder=str(smoke_encoder), steps=30, image_size=32, num_uavs=2,
                                           max_steps=12, learning_starts=10, batch_size=8, buffer_size=200,
                                           out=str(out)))
    assert model_path == out / "model.zip" and model_path.is_file()
    assert list((out / "tensorboard").rglob("events.out.tfevents.*"))
    policy = load_sb3_policy(f"sb3:{model_path}", gymnasium.make(SINGLE_UAV_ID, **SMOKE_SIM).unwrapped.config)
    actions = policy.act({"depth": np.full((2, 4, 32, 32), 5.0, np.float32), "goal": np.ones((2, 3), np.float32),
                          "velocity": np.zeros((2, 3), np.float32)})
    assert actions.shape == (2, 3) and np.all(np.abs(actions) <= 1)
    result = CliRunner().invoke(app, [
        "evaluate", "--policy", f"sb3=sb3:{model_path}", "--policy", "scripted", "--suite", "cuboids",
        "--episodes", "1", "--seeds", "1", "--preset", "smoke", "--out", str(tmp_path / "eval")])
    assert result.exit_code == 0, result.output[-3000:]
    doc = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert doc["labels"] == ["sb3", "scripted"]
    assert doc["scenarios"][0]["results"]["sb3"]["trials"] == 2  # 1 episode x 2 UAVs


def test_evaluate_refuses_an_sb3_model_for_other_observations(tmp_path):
    env = gymnasium.make(SINGLE_UAV_ID, **{**SMOKE_SIM, "image_size": 16})
    model = SAC("MultiInputPolicy", env, buffer_size=10, policy_kwargs={"net_arch": [8]})
    model.save(tmp_path / "small.zip")
    with pytest.raises(UserError, match="trained on observations"):
        load_sb3_policy(f"sb3:{tmp_path / 'small.zip'}", gymnasium.make(SINGLE_UAV_ID, **SMOKE_SIM).unwrapped.config)
    with pytest.raises(UserError, match="does not exist"):
        load_sb3_policy(f"sb3:{tmp_path / 'none.zip'}", env.unwrapped.config)


def test_on_and_off_policy_models_both_load_with_their_algorithm(tmp_path):
    """PPO's and A2C's policies live in stable_baselines3.common: their algorithm is read from their settings. Every
    algorithm SB3 ships for continuous actions loads (DQN's are discrete: no crl world flies them)."""
    from stable_baselines3 import A2C, DDPG, PPO, TD3

    env = gymnasium.make(SINGLE_UAV_ID, **SMOKE_SIM)
    for algorithm in (PPO, A2C, SAC, TD3, DDPG):
        extra = {SAC: {"buffer_size": 10}, TD3: {"buffer_size": 10}, DDPG: {"buffer_size": 10},
                 PPO: {"n_steps": 8, "batch_size": 8}, A2C: {"n_steps": 8}}[algorithm]
        algorithm("MultiInputPolicy", env, policy_kwargs={"net_arch": [8]}, **extra).save(tmp_path / "model.zip")
        policy = load_sb3_policy(f"sb3:{tmp_path / 'model.zip'}", env.unwrapped.config)
        assert type(policy.model) is algorithm


def test_a_model_whose_extractor_module_is_missing_names_the_module(tmp_path, monkeypatch):
    (tmp_path / "my_extractor.py").write_text(
        "from stable_baselines3.common.torch_layers import CombinedExtractor\n"
        "class MyExtractor(CombinedExtractor):\n    pass\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    from my_extractor import MyExtractor

    env = gymnasium.make(SINGLE_UAV_ID, **SMOKE_SIM)
    SAC("MultiInputPolicy", env, buffer_size=10,
        policy_kwargs={"net_arch": [8], "features_extractor_class": MyExtractor}).save(tmp_path / "custom.zip")
    monkeypatch.syspath_prepend(str(tmp_path / "elsewhere"))
    monkeypatch.delitem(sys.modules, "my_extractor")
    (tmp_path / "my_extractor.py").unlink()
    with pytest.raises(UserError, match="holds my_extractor.MyExtractor in its 'policy_kwargs' entry"):
        load_sb3_policy(f"sb3:{tmp_path / 'custom.zip'}", env.unwrapped.config)  # a class of the user's: code
    with pytest.raises(UserError, match="needs the module 'my_extractor'"):
        load_sb3_policy(f"sb3-trusted:{tmp_path / 'custom.zip'}", env.unwrapped.config)


FLEET_SIM = {**SMOKE_SIM, "image_size": 16, "dynamics": "kinematic"}


def test_a_single_uav_model_loads_on_the_fleet(tmp_path):
    """One observation space for both envs: SB3 refused this with "Observation spaces do not match"."""
    from stable_baselines3 import PPO

    from crl.integrations.sb3 import supersuit_vec_env

    model = PPO("MultiInputPolicy", gymnasium.make(SINGLE_UAV_ID, **FLEET_SIM), n_steps=8, batch_size=8, n_epochs=1,
                policy_kwargs={"net_arch": [8]}, seed=0)
    model.learn(8)
    model.save(tmp_path / "single.zip")
    fleet = supersuit_vec_env(observation="dict", **FLEET_SIM)
    loaded = PPO.load(tmp_path / "single.zip", env=fleet)
    actions, _ = loaded.predict(fleet.reset(), deterministic=True)
    assert actions.shape == (FLEET_SIM["num_uavs"], 3)
    fleet.close()


def rollout_observations(seed: int) -> np.ndarray:
    """[UAV, step, observation] of PPO's first rollout (8 steps per UAV)."""
    from stable_baselines3 import PPO

    from crl.integrations.sb3 import supersuit_vec_env

    venv = supersuit_vec_env(observation="box", **FLEET_SIM)
    model = PPO("MlpPolicy", venv, n_steps=8, batch_size=16, n_epochs=1, policy_kwargs={"net_arch": [8]}, seed=seed)
    model.learn(8 * venv.num_envs)
    venv.close()
    # After training the buffer holds its arrays flattened UAV-major (SB3's swap_and_flatten).
    return model.rollout_buffer.observations.reshape(venv.num_envs, 8, -1).copy()


def test_ppo_seed_makes_the_supersuit_fleet_repeatable():
    """The documented way: ``PPO(..., seed=s)`` on ``supersuit_vec_env`` seeds the worlds and the policy."""
    from crl.sim import parallel_env

    first = rollout_observations(seed=3)
    np.testing.assert_array_equal(first, rollout_observations(seed=3))
    world = parallel_env(black_death=True, observation="box", **FLEET_SIM)
    reset, _ = world.reset(seed=3)  # the world PPO's first reset started: seeded, not the config's default
    np.testing.assert_array_equal(first[:, 0], np.stack([reset[agent] for agent in world.possible_agents]))
    assert not np.array_equal(first[:, 0], rollout_observations(seed=4)[:, 0])


def test_black_death_monitor_reports_each_uavs_own_episode():
    """SB3's episode length under black death is the UAV's flight, not the world's: a UAV that ends
    early reports its own few steps (a plain VecMonitor reported the world's length for all)."""
    from stable_baselines3.common.vec_env import VecMonitor

    from crl.integrations.sb3 import supersuit_vec_env
    from crl.sim.builtin_policies import ScriptedPolicy

    fleet = {"num_uavs": 8, "num_obstacles": 4, "image_size": 16, "max_steps": 60, "dynamics": "kinematic"}
    venv = supersuit_vec_env(**fleet)
    world = venv.venv.venv.vec_envs[0].par_env  # the one world behind the SuperSuit vector
    policy = ScriptedPolicy(world.config)
    venv.seed(1)  # under the scripted policy its UAVs end at steps 6 to 45
    obs = venv.reset()
    flown, returns, steps, dones = np.zeros(8, int), np.zeros(8), 0, np.zeros(8, bool)
    while not dones.any():
        flown += world.env.active  # a UAV's step counts while it flies into it
        obs, rewards, dones, infos = venv.step(policy.act(obs))
        returns, steps = returns + rewards, steps + 1
    assert dones.all() and flown.min() < steps  # some UAV finished long before the world
    assert [info["episode"]["l"] for info in infos] == flown.tolist()
    np.testing.assert_allclose([info["episode"]["r"] for info in infos], returns, rtol=1e-5)
    assert venv.episode_count == 8 and isinstance(venv, VecMonitor)  # SB3's own monitor checks pass
    venv.close()


def _with_entry(source, target, key, payload) -> None:
    """``source``'s zip with the ``key`` entry of its data replaced by the cloudpickle of ``payload``."""
    import base64
    import zipfile

    import cloudpickle

    with zipfile.ZipFile(source) as archive:
        files = {name: archive.read(name) for name in archive.namelist()}
    data = json.loads(files["data"])
    data[key] = {":type:": "<class 'function'>", ":serialized:": base64.b64encode(cloudpickle.dumps(payload)).decode()}
    files["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(target, "w") as archive:
        for name, content in files.items():
            archive.writestr(name, content)


class _Evil:
    """Unpickles by calling os.system (how SB3's loader ran a shell command from a zip)."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        import os

        return os.system, (f"touch {self.marker}",)


@pytest.mark.parametrize("key", ["lr_schedule", "policy_class", "observation_space"])
def test_a_zip_with_pickled_code_runs_none_of_it(tmp_path, key):
    """Case: `crl evaluate --policy sb3:evil.zip` ran a pickled os.system. An entry only training reads is replaced,
    one a policy needs is refused in one line naming it; the code runs in neither."""
    env = gymnasium.make(SINGLE_UAV_ID, **SMOKE_SIM)
    SAC("MultiInputPolicy", env, buffer_size=10, policy_kwargs={"net_arch": [8]}).save(tmp_path / "model.zip")
    marker = tmp_path / "ran"
    _with_entry(tmp_path / "model.zip", tmp_path / "evil.zip", key, _Evil(marker))
    if key == "lr_schedule":
        policy = load_sb3_policy(f"sb3:{tmp_path / 'evil.zip'}", env.unwrapped.config)
        assert type(policy.model) is SAC
    else:
        with pytest.raises(UserError, match=f"holds posix.system in its '{key}' entry"):
            load_sb3_policy(f"sb3:{tmp_path / 'evil.zip'}", env.unwrapped.config)
    assert not marker.exists()
