"""Writer -> reader on synthetic rows with known values (no simulator involved)."""

import json
import pickle
import re
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from crl.config import CollectConfig, SimConfig, to_dict
from crl.data import PairedDepthDataset, check, iterate_episodes, pack, schema
from crl.data.manifest import new_manifest, save_manifest
from crl.data.shard import ShardWriter, sha256_of, shard_name
from crl.errors import UserError

pytestmark = pytest.mark.xdist_group("test_data_roundtrip")  # its module fixtures are built once, on one worker

VARIANTS = ("cube", "sphere", "none")
LAYOUT = schema.Layout(VARIANTS, image_size=16, num_uavs=2, num_obstacles=1)
# Steps flown per (episode, agent); shard 0 holds episodes 0-1, shard 1 episode 2.
LENGTHS = {0: (6, 3), 1: (2, 5), 2: (1, 7)}
SHARDS = ((0, 1), (2,))


def synthetic_final(episode: int) -> dict:
    """Each UAV's final observation: depth offset from the rows' range so a mix-up shows."""
    rng = np.random.default_rng([episode, 9])
    depth = rng.integers(30000, 40000, (2, len(VARIANTS), LAYOUT.image_size, LAYOUT.image_size)).astype(np.uint16)
    return {"depth": depth, "d_min": schema.millimetres_to_metres(depth.reshape(2, len(VARIANTS), -1).min(axis=2)),
            "pose": rng.normal(size=(2, 6)), "velocity": rng.normal(size=(2, 3)), "goal": rng.normal(size=(2, 3))}


def synthetic_episode(episode: int, rng: np.random.Generator, lengths: tuple[int, int] | None = None
                      ) -> tuple[dict, dict]:
    """One episode's rows and table entry; ``lengths``: steps per UAV (default ``LENGTHS[episode]``)."""
    lengths = LENGTHS[episode] if lengths is None else lengths
    agent = np.concatenate([np.full(n, a) for a, n in enumerate(lengths)])
    step = np.concatenate([np.arange(n) for n in lengths])
    count, size = len(step), LAYOUT.image_size
    depth = rng.integers(200, 20000, (count, len(VARIANTS), size, size)).astype(np.uint16)
    last = np.r_[np.diff(agent) != 0, True]
    rows = {
        "episode": np.full(count, episode), "agent": agent, "step": step, "depth": depth,
        "d_min": schema.millimetres_to_metres(depth.reshape(count, len(VARIANTS), -1).min(axis=2)),
        "pose": rng.normal(size=(count, 6)), "velocity": rng.normal(size=(count, 3)),
        "goal": rng.normal(size=(count, 3)), "action": rng.uniform(-1, 1, (count, 3)),
        "reward": rng.normal(size=count), "terminal": last & (agent == 0), "truncated": last & (agent == 1),
    }
    entry = {"episode": episode, "reset_seed": 100 + episode, "policy_seed": 200 + episode, "steps": max(lengths),
             "start": rng.normal(size=(2, 3)), "goal_position": rng.normal(size=(2, 3)),
             "obstacle_position": rng.normal(size=(1, 3)), "obstacle_yaw": [0.5],
             "obstacle_shape": [["cube"], ["sphere"], ["none"]], "outcome": ["arrived", "timeout"],
             "path_length": [1.0, 2.0], "flight_time": [1.2, 1.4], "start_goal_distance": [3.0, 4.0]}
    return rows, entry


def write_synthetic(folder: Path, version: int = schema.FORMAT_VERSION, lengths: dict | None = None,
                    shards: tuple[tuple[int, ...], ...] = SHARDS) -> dict:
    """A hand-made dataset at schema ``version``, episodes in ``shards`` (default: two shards); returns every
    episode's rows. ``lengths``: steps per UAV of each episode (default ``LENGTHS``)."""
    lengths = LENGTHS if lengths is None else lengths
    config = to_dict(CollectConfig(sim=SimConfig(num_uavs=2, num_obstacles=1, image_size=16),
                                   variants=list(VARIANTS), episodes=len(lengths),
                                   episodes_per_shard=max(map(len, shards))))
    manifest = new_manifest(config, LAYOUT, {"base": 0, "rule": "synthetic", "episodes": []}, len(shards))
    manifest["version"] = version
    rng = np.random.default_rng(0)
    written = {}
    for index, episodes in enumerate(shards):
        path = folder / "shards" / shard_name(index)
        attrs = {schema.ATTR_CONFIG: json.dumps(config), schema.ATTR_FINGERPRINT: manifest["fingerprint"],
                 schema.ATTR_FIRST_EPISODE: episodes[0]}
        with ShardWriter(path, LAYOUT, "gzip", attrs, version=version) as writer:
            for episode in episodes:
                written[episode] = synthetic_episode(episode, rng, lengths[episode])[0]
                entry = synthetic_episode(episode, np.random.default_rng(episode), lengths[episode])[1]
                writer.append_episode(written[episode], entry,
                                      synthetic_final(episode) if schema.has_final(version) else None)
        manifest["shards"].append({"name": path.name, "first_episode": episodes[0], "episodes": len(episodes),
                                   "rows": writer.rows, "bytes": path.stat().st_size, "sha256": sha256_of(path)})
    manifest.update(rows=sum(s["rows"] for s in manifest["shards"]), complete=True)
    save_manifest(folder, manifest)
    return {name: np.concatenate([written[e][name] for e in sorted(written)]) for name in written[0]}


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    """(folder, every episode's rows) of a hand-made current-version dataset in two shards."""
    folder = tmp_path_factory.mktemp("synthetic") / "paired"
    return folder, write_synthetic(folder)


def test_synthetic_dataset_passes_check(synthetic):
    report = check(synthetic[0])
    assert report.ok, report.problems
    assert report.files_checked == 2 and report.rows_checked == sum(map(sum, LENGTHS.values()))


def test_round_trip_gives_back_every_field(synthetic):
    folder, rows = synthetic
    dataset = PairedDepthDataset(folder, stack=1, split="all")
    assert len(dataset) == len(rows["step"])
    assert dataset.variants == list(VARIANTS) and dataset.image_size == 16 and dataset.stack == 1
    assert dataset.sim_config.num_uavs == 2
    for item in range(len(dataset)):
        sample = dataset[item]
        assert sample["depth"].dtype == torch.float32
        np.testing.assert_array_equal(sample["depth"][:, 0].numpy(), rows["depth"][item] / np.float32(1000))
        for name in ("velocity", "goal", "action", "reward", "d_min"):
            np.testing.assert_array_equal(sample[name].numpy(), rows[name][item].astype(np.float32))
        for name in ("episode", "agent", "step"):
            assert int(sample[name]) == rows[name][item]


def test_stacks_repeat_the_first_frame_at_episode_start(synthetic):
    folder, rows = synthetic
    dataset = PairedDepthDataset(folder, stack=4, split="all")
    frames = rows["depth"] / np.float32(1000)  # [rows, V, H, W]
    # Episode 0, agent 1 flies 3 steps from row 6; episode 2, agent 0 flies 1 step.
    for item, expected_rows in {6: [6, 6, 6, 6], 7: [6, 6, 6, 7], 8: [6, 6, 7, 8], 5: [2, 3, 4, 5]}.items():
        stack = dataset[item]["depth"].numpy()
        assert stack.shape == (3, 4, 16, 16)
        np.testing.assert_array_equal(stack, frames[expected_rows].transpose(1, 0, 2, 3))
    first_of_last_episode = len(rows["step"]) - 8
    stack = dataset[first_of_last_episode]["depth"].numpy()
    np.testing.assert_array_equal(stack, np.repeat(frames[first_of_last_episode][:, None], 4, axis=1))


def test_variants_are_picked_and_ordered_by_name(synthetic):
    folder, rows = synthetic
    dataset = PairedDepthDataset(folder, stack=2, variants=["none", "cube"], split="all")
    sample = dataset[3]
    np.testing.assert_array_equal(sample["depth"][:, -1].numpy(), rows["depth"][3][[2, 0]] / np.float32(1000))
    np.testing.assert_array_equal(sample["d_min"].numpy(), rows["d_min"][3][[2, 0]])
    with pytest.raises(UserError, match="triangle"):
        PairedDepthDataset(folder, variants=["triangle"])


def test_splits_hold_whole_episodes(synthetic):
    folder, _ = synthetic
    train = PairedDepthDataset(folder, split="train", val_fraction=0.34, seed=1)
    val = PairedDepthDataset(folder, split="val", val_fraction=0.34, seed=1)
    everything = PairedDepthDataset(folder, split="all")
    assert not set(train.episodes) & set(val.episodes)
    assert len(train) + len(val) == len(everything)


def test_dataloader_workers_open_their_own_files(synthetic):
    folder, _ = synthetic
    dataset = PairedDepthDataset(folder, stack=4, split="all")
    dataset[0]  # a handle is open in this process now; workers must not reuse it
    pickle.loads(pickle.dumps(dataset))  # handles are dropped when pickled

    def batches(workers):
        loader = torch.utils.data.DataLoader(dataset, batch_size=5, num_workers=workers)
        return [batch["depth"] for batch in loader]

    for serial, parallel in zip(batches(0), batches(2), strict=True):
        assert torch.equal(serial, parallel)


def test_packed_file_reads_and_checks_like_the_folder(synthetic, tmp_path):
    folder, _ = synthetic
    packed = pack(folder, tmp_path / "paired.h5")
    assert check(packed).ok
    from_folder = PairedDepthDataset(folder, split="all")
    from_packed = PairedDepthDataset(packed, split="all")
    assert len(from_folder) == len(from_packed)
    for item in (0, 7, len(from_folder) - 1):
        for name, value in from_folder[item].items():
            assert torch.equal(value, from_packed[item][name]), name


def docs_h5py_example() -> str:
    text = (Path(__file__).parents[1] / "docs" / "dataset.md").read_text()
    section = text[text.index("## Reading it with plain h5py"):]
    return section[section.index("```python") + len("```python"):section.index("```", section.index("```python") + 9)]


def test_plain_h5py_reads_a_paired_stack_without_crl(synthetic):
    """The docs/dataset.md example, run where importing crl would be noticed."""
    folder, rows = synthetic
    shard = folder / "shards" / shard_name(0)
    example = docs_h5py_example()
    assert len(example.strip().splitlines()) == 5
    # Row 100 becomes 7 before the path goes in: a temporary folder's name may hold "100" too (pytest-100).
    snippet = "import sys\n" + re.sub(r"\b100\b", "7", example).replace("data/paired/shards/shard-00000.h5", str(shard))
    snippet += '\nprint(",".join(map(str, variants)), stack.shape, rows.tolist(), float(stack[-1, 1, 0, 0]), ' \
        '"crl" in sys.modules)\n'
    output = subprocess.run([sys.executable, "-c", snippet], capture_output=True, text=True, check=True).stdout
    expected = rows["depth"][7, 1, 0, 0] / 1000.0
    assert output.split() == ["cube,sphere,none", "(4,", "3,", "16,", "16)", "[6,", "6,", "6,", "7]",
                              str(expected), "False"]


def test_docs_describe_every_stored_array():
    text = (Path(__file__).parents[1] / "docs" / "dataset.md").read_text()
    for field in schema.ROW_FIELDS + schema.EPISODE_FIELDS + schema.FINAL_FIELDS:
        assert f"| `{field.name}` | {field.dtype.str.lstrip('|<>') if field.dtype == schema.TEXT else field.dtype} |" \
            in text


def test_a_failed_write_leaves_no_shard_behind(tmp_path):
    path = tmp_path / "shards" / shard_name(0)
    with pytest.raises(ValueError, match="shape"):
        with ShardWriter(path, LAYOUT, "lzf", {}) as writer:
            rows, entry = synthetic_episode(0, np.random.default_rng(0))
            writer.append_episode({**rows, "pose": rows["pose"][:, :3]}, entry, synthetic_final(0))
    assert list(path.parent.iterdir()) == []


def test_every_array_carries_its_unit(synthetic):
    folder, _ = synthetic
    with h5py.File(folder / "shards" / shard_name(0), "r") as handle:
        for group, fields in schema.groups(schema.FORMAT_VERSION):
            for field in fields:
                attrs = handle[schema.label(group, field.name)].attrs
                assert attrs["unit"] == field.unit and attrs["description"] == field.description


def test_episodes_give_each_uav_its_rows_then_its_final_observation(synthetic):
    folder, rows = synthetic
    episodes = list(iterate_episodes(folder))
    assert [(e.episode, e.agent, len(e)) for e in episodes] == [
        (episode, agent, n) for episode, lengths in LENGTHS.items() for agent, n in enumerate(lengths)]
    start = 0
    for uav in episodes:
        final = synthetic_final(uav.episode)
        span = slice(start, start + len(uav))
        np.testing.assert_array_equal(uav.depth[:-1], rows["depth"][span])
        np.testing.assert_array_equal(uav.depth[-1], final["depth"][uav.agent])
        np.testing.assert_array_equal(uav.goal[-1], final["goal"][uav.agent].astype(np.float32))
        np.testing.assert_array_equal(uav.actions, rows["action"][span].astype(np.float32))
        assert uav.terminations[-1] or uav.truncations[-1]
        observations = uav.observations(stack=4, variant="sphere")
        assert observations["depth"].shape == (len(uav) + 1, 4, 16, 16)
        np.testing.assert_array_equal(observations["depth"][-1, -1], final["depth"][uav.agent, 1] / np.float32(1000))
        np.testing.assert_array_equal(observations["depth"][0], np.repeat(observations["depth"][0, :1], 4, axis=0))
        start += len(uav)


def test_version_1_datasets_still_read_check_and_pack(tmp_path):
    folder = tmp_path / "v1"
    rows = write_synthetic(folder, version=1)
    assert check(folder).ok, check(folder).problems
    dataset = PairedDepthDataset(folder, stack=2, split="all")
    np.testing.assert_array_equal(dataset[3]["depth"][:, -1].numpy(), rows["depth"][3] / np.float32(1000))
    episodes = list(iterate_episodes(folder))
    assert not episodes[0].has_final and len(episodes[0].depth) == len(episodes[0])
    packed = pack(folder, tmp_path / "v1.h5")
    assert check(packed).ok and h5py.File(packed, "r").attrs["version"] == 1


def test_a_missing_final_observation_is_reported(synthetic, tmp_path):
    import shutil

    folder = tmp_path / "damaged"
    shutil.copytree(synthetic[0], folder)
    packed = pack(folder, tmp_path / "p.h5")
    with h5py.File(packed, "r+") as handle:
        handle["final/row"][0] += 1
    assert any("final observations do not match" in p for p in check(packed).problems)
