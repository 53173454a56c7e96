"""The offline-RL view of a collected dataset: final observations against the simulator's, the
episode iterator, and the Minari export loaded back."""

import numpy as np
import pytest

from crl.config import CollectConfig, from_dict
from crl.data import iterate_episodes, open_dataset, schema
from crl.errors import UserError
from crl.sim import MultiUAVEnv


def replay_final_observations(dataset_path):
    """Fly episode 0 again from its reset seed with the stored actions; each UAV's observation after
    its last step, as the simulator gives it."""
    manifest = open_dataset(dataset_path).manifest
    config = from_dict(CollectConfig, manifest["config"])
    episodes = [e for e in iterate_episodes(dataset_path) if e.episode == 0]
    finals = {}
    with MultiUAVEnv(config.sim) as env:
        env.reset(seed=episodes[0].reset_seed)
        step = 0
        while env.active.any():
            flying = env.active.copy()
            actions = np.zeros((env.num_uavs, 3), np.float32)
            for uav in episodes:
                if step < len(uav):
                    actions[uav.agent] = uav.actions[step]
            obs, *_ = env.step(actions)
            frames = env.render_variants(config.variants)
            for i in np.flatnonzero(flying & ~env.active):
                finals[int(i)] = {"depth": frames[:, i], "velocity": obs["velocity"][i], "goal": obs["goal"][i],
                                  "pose": env.pose()[i], "stack": obs["depth"][i]}
            step += 1
    return episodes, finals


def test_final_observations_are_the_simulators(smoke_dataset):
    episodes, finals = replay_final_observations(smoke_dataset)
    assert sorted(finals) == [uav.agent for uav in episodes]
    for uav in episodes:
        final = finals[uav.agent]
        assert uav.has_final and len(uav.depth) == len(uav) + 1
        np.testing.assert_array_equal(uav.depth[-1], schema.depth_to_millimetres(final["depth"]))
        np.testing.assert_array_equal(uav.velocity[-1], final["velocity"])
        np.testing.assert_array_equal(uav.goal[-1], final["goal"])
        np.testing.assert_array_equal(uav.pose[-1], final["pose"])
        # The whole final stack the UAV saw, as the Gymnasium env gives it (to the mm rounding).
        stacked = uav.observations(stack=final["stack"].shape[0])["depth"][-1]
        np.testing.assert_allclose(stacked, final["stack"], atol=5e-4)


def test_minari_export_round_trips_rows_and_final_observations(smoke_dataset, tmp_path, monkeypatch):
    minari = pytest.importorskip("minari")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    from typer.testing import CliRunner

    from crl.cli import app
    from crl.sim.adapters import SingleUAVGymEnv

    result = CliRunner().invoke(app, ["data", "export", str(smoke_dataset), "--format", "minari",
                                      "--variant", "sphere", "--dataset-id", "crl/smoke-sphere-v0"])
    assert result.exit_code == 0, result.output
    assert "crl/smoke-sphere-v0" in result.output and (tmp_path / "minari" / "crl" / "smoke-sphere-v0").is_dir()
    loaded = minari.load_dataset("crl/smoke-sphere-v0")
    ours = list(iterate_episodes(smoke_dataset))
    assert loaded.total_episodes == len(ours) and loaded.total_steps == sum(len(e) for e in ours)
    stack = open_dataset(smoke_dataset).manifest["stack"]
    for theirs, mine in zip(loaded.iterate_episodes(), ours, strict=True):
        expected = mine.observations(stack, "sphere")
        for key in ("depth", "velocity", "goal"):
            np.testing.assert_array_equal(theirs.observations[key], expected[key])  # incl. the final one
        np.testing.assert_array_equal(theirs.actions, mine.actions)
        np.testing.assert_array_equal(theirs.rewards, mine.rewards)
        np.testing.assert_array_equal(theirs.terminations, mine.terminations)
        np.testing.assert_array_equal(theirs.truncations, mine.truncations)
    env = loaded.recover_environment()
    assert isinstance(env.unwrapped, SingleUAVGymEnv) and env.unwrapped.config.shape == "sphere"
    sim = from_dict(CollectConfig, open_dataset(smoke_dataset).manifest["config"]).sim
    assert env.unwrapped.config.image_size == sim.image_size and env.unwrapped.config.num_uavs == sim.num_uavs
    assert env.observation_space == loaded.observation_space and env.action_space == loaded.action_space
    env.close()
    again = CliRunner().invoke(app, ["data", "export", str(smoke_dataset), "--dataset-id", "crl/smoke-sphere-v0"])
    assert again.exit_code != 0 and isinstance(again.exception, UserError)


def test_minari_export_refuses_an_unknown_variant(smoke_dataset, tmp_path, monkeypatch):
    pytest.importorskip("minari")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    from crl.integrations.minari import export_minari

    with pytest.raises(UserError, match="variant of this dataset 'cylinder'"):
        export_minari(smoke_dataset, variant="cylinder")
