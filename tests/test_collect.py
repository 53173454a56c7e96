"""``collect`` on the real simulator: what a row holds, determinism, refusals and bad inputs."""

import dataclasses
import json
import shutil

import h5py
import numpy as np
import pytest

from crl.collect import collect
from crl.collect.worker import episode_seeds
from crl.config import CollectConfig, build
from crl.data import PairedDepthDataset, check
from crl.errors import UserError
from crl.policy_source import make_policy
from crl.sim import MultiUAVEnv


def smoke_config(out, **overrides) -> CollectConfig:
    return build(CollectConfig, "smoke", out=str(out), **overrides)


def shard_digests(folder) -> list[str]:
    manifest = json.loads((folder / "manifest.json").read_text())
    return [(entry["name"], entry["sha256"]) for entry in manifest["shards"]]


def test_smoke_dataset_is_complete_and_valid(smoke_dataset):
    manifest = json.loads((smoke_dataset / "manifest.json").read_text())
    assert manifest["complete"] and manifest["episodes"] == 2 and manifest["shard_count"] == 2
    assert manifest["variants"] == ["cube", "sphere", "none"] and manifest["config"]["sim"]["shape"] == "cube"
    assert manifest["seeds"]["episodes"] == [list(episode_seeds(0, k)) for k in range(2)]
    assert check(smoke_dataset).ok


def test_rows_are_what_the_simulator_showed(smoke_dataset):
    """Replay episode 1 by hand: every stored stack equals the env's observed stack (to the mm)."""
    dataset = PairedDepthDataset(smoke_dataset, stack=4, split="all")
    sim = dataset.sim_config
    reset_seed, policy_seed = episode_seeds(0, 1)
    env = MultiUAVEnv(sim)
    obs = env.reset(seed=reset_seed)
    policy = make_policy("scripted", sim, policy_seed)
    items = {(int(a), int(s)): i for i, (e, a, s) in enumerate(zip(dataset._fields["episode"], dataset._fields["agent"],
                                                                    dataset._fields["step"])) if e == 1}
    compared = 0
    while env.active.any():
        flying = np.flatnonzero(env.active)
        sphere = env.render_variants(["sphere"])[0]
        actions = policy.act(obs)
        for agent in flying:
            sample = dataset[items[(agent, env.step_count)]]
            np.testing.assert_allclose(sample["depth"][0].numpy(), obs["depth"][agent], atol=5e-4)
            np.testing.assert_allclose(sample["depth"][1, -1].numpy(), sphere[agent], atol=5e-4)
            np.testing.assert_allclose(sample["goal"].numpy(), obs["goal"][agent])
            np.testing.assert_allclose(sample["action"].numpy(), actions[agent])
            compared += 1
        obs, reward, terminated, truncated, info = env.step(actions)
        if truncated.any():
            break
    env.close()
    assert compared == len(items)


@pytest.mark.slow
def test_workers_1_and_2_write_identical_shards(tmp_path):
    one = collect(smoke_config(tmp_path / "one", episodes=3, workers=1), show_progress=False)
    two = collect(smoke_config(tmp_path / "two", episodes=3, workers=2), show_progress=False)
    assert one.rows == two.rows > 0
    assert shard_digests(tmp_path / "one") == shard_digests(tmp_path / "two")
    with h5py.File(tmp_path / "one/shards/shard-00002.h5") as a, h5py.File(tmp_path / "two/shards/shard-00002.h5") as b:
        assert np.array_equal(a["depth"][:], b["depth"][:])


def test_rerun_resumes_repairs_and_refuses_other_settings(smoke_dataset, tmp_path):
    folder = tmp_path / "paired"
    shutil.copytree(smoke_dataset, folder)
    (folder / "shards" / "shard-00001.h5").unlink()
    resumed = collect(smoke_config(folder), show_progress=False)
    assert (resumed.shards_skipped, resumed.shards_written) == (1, 1)
    assert shard_digests(folder) == shard_digests(smoke_dataset)

    damaged = folder / "shards" / "shard-00000.h5"
    data = bytearray(damaged.read_bytes())
    data[len(data) // 2] ^= 0xFF
    damaged.write_bytes(bytes(data))
    repaired = collect(smoke_config(folder), show_progress=False)
    assert (repaired.shards_skipped, repaired.shards_written) == (1, 1)
    assert shard_digests(folder) == shard_digests(smoke_dataset) and check(folder).ok

    with pytest.raises(UserError, match=r"other settings \(sim.num_uavs: 2 -> 3\).*--overwrite"):
        collect(smoke_config(folder, **{"sim.num_uavs": 3}), show_progress=False)
    started_over = collect(smoke_config(folder, overwrite=True, **{"sim.num_uavs": 3}), show_progress=False)
    assert started_over.shards_skipped == 0
    assert json.loads((folder / "manifest.json").read_text())["num_uavs"] == 3


def test_first_variant_is_flown_and_none_renders_no_obstacles(tmp_path):
    config = smoke_config(tmp_path / "paired", episodes=1, variants=["sphere", "none"])
    collect(config, show_progress=False)
    dataset = PairedDepthDataset(tmp_path / "paired", stack=1, split="all")
    assert dataset.sim_config.shape == "sphere" and dataset.variants == ["sphere", "none"]
    with h5py.File(tmp_path / "paired/shards/shard-00000.h5") as handle:
        shapes = handle["episodes/obstacle_shape"][0].astype(str).tolist()
    assert shapes == [["sphere", "sphere"], ["none", "none"]]
    # With no obstacles nothing can be nearer than with them.
    assert (dataset._fields["d_min"][:, 1] >= dataset._fields["d_min"][:, 0]).all()


@pytest.mark.slow
def test_a_trained_policy_flies_the_collection(smoke_policy, tmp_path):
    from crl.data.shard import sha256_of
    from crl.finetune import load_policy

    folder = tmp_path / "paired"
    collect(smoke_config(folder, episodes=1, policy=str(smoke_policy)), show_progress=False)
    assert check(folder).ok
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["policy_sha256"] == sha256_of(smoke_policy)
    dataset = PairedDepthDataset(folder, split="all")
    env = MultiUAVEnv(dataset.sim_config)
    obs = env.reset(seed=episode_seeds(0, 0)[0])
    first_actions = load_policy(smoke_policy, dataset.sim_config).act(obs)
    env.close()
    at_reset = np.flatnonzero(dataset._fields["step"] == 0)
    np.testing.assert_allclose(dataset._fields["action"][at_reset], first_actions, atol=1e-6)


def test_a_file_that_is_not_a_policy_is_refused_before_any_work(tmp_path):
    checkpoint = tmp_path / "policy.pt"
    checkpoint.write_bytes(b"not a policy")
    with pytest.raises(UserError, match="policy"):
        collect(smoke_config(tmp_path / "paired", policy=str(checkpoint)), show_progress=False)
    assert not (tmp_path / "paired").exists()


@pytest.mark.slow
@pytest.mark.parametrize("arguments, message", [
    (["collect", "--variants", "cube,blob"], "unknown variant 'blob'"),
    (["collect", "--variants", "none,cube"], "first variant 'none'"),
    (["collect", "--episodes", "-3"], "episodes -3 is not valid"),
    (["collect", "--set", "sim.image_size=5"], "image size 5"),
    (["collect", "--policy", "elsewhere/policy.pt"], "neither scripted nor seeker nor random"),
    (["data", "info", "{tmp}/missing"], "does not exist"),
    (["data", "check", "{tmp}/foreign.txt"], "neither a dataset folder nor an HDF5 file"),
    (["data", "info", "{tmp}/future"], "schema version 99, newer than this crl reads"),
])
def test_bad_inputs_give_one_line_and_exit_2(arguments, message, tmp_path, crl_in_process):
    (tmp_path / "foreign.txt").write_text("not a dataset")
    (tmp_path / "future").mkdir()
    (tmp_path / "future/manifest.json").write_text(json.dumps({"format": "crl-paired-depth", "version": 99}))
    arguments = [a.format(tmp=tmp_path) for a in arguments]
    if arguments[0] == "collect":
        arguments += ["--preset", "smoke", "--out", str(tmp_path / "out")]
    result = crl_in_process(*arguments)
    assert result.returncode == 2, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.startswith("error:")]
    assert len(lines) == 1 and message in lines[0], result.stderr
    assert "Traceback" not in result.stderr


def test_collect_config_validation_names_the_value(tmp_path):
    with pytest.raises(UserError, match="repeat"):
        build(CollectConfig, "smoke", variants="cube,cube")
    with pytest.raises(UserError, match="backend"):
        build(CollectConfig, "smoke", backend="spark")
    # Names owned by other layers (compressions: crl.data; shapes: crl.sim) are checked as collect starts.
    for settings, word in (({"compression": "zip"}, "compression"), ({"variants": "cube,torus"}, "torus")):
        with pytest.raises(UserError, match=word):
            collect(build(CollectConfig, "smoke", out=str(tmp_path / "never"), **settings), show_progress=False)
        assert not (tmp_path / "never").exists()
    assert dataclasses.replace(build(CollectConfig, "smoke"), workers=2).workers == 2
