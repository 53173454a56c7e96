"""``crl data check`` names each kind of damage; the other tools refuse what they can't read."""

import json
import shutil

import h5py
import pytest

from crl.data import check, info, open_dataset, pack
from crl.data.shard import sha256_of
from crl.errors import UserError


@pytest.fixture
def dataset(smoke_dataset, tmp_path):
    """A private copy of the smoke dataset to damage."""
    copy = tmp_path / "paired"
    shutil.copytree(smoke_dataset, copy)
    return copy


def shard(folder, index=0):
    return folder / "shards" / f"shard-{index:05d}.h5"


def flip_byte(path, offset):
    data = bytearray(path.read_bytes())
    data[offset] ^= 0xFF
    path.write_bytes(bytes(data))


def test_an_intact_dataset_has_no_problems(dataset):
    report = check(dataset)
    assert report.ok, report.problems
    assert report.files_checked == 2


def test_truncated_shard_is_named(dataset):
    path = shard(dataset, 1)
    size = path.stat().st_size
    with open(path, "r+b") as handle:
        handle.truncate(size // 2)
    assert check(dataset).problems == [f"shard-00001.h5 is truncated ({size // 2} of {size} bytes)"]


def test_flipped_byte_is_named(dataset):
    path = shard(dataset, 0)
    flip_byte(path, path.stat().st_size // 2)
    assert check(dataset).problems == ["shard-00000.h5 is altered (its sha256 differs from the manifest)"]


def test_missing_shard_is_named(dataset):
    shard(dataset, 1).unlink()
    assert check(dataset).problems == ["shard-00001.h5 is missing"]


def test_every_problem_is_listed_and_cli_exits_1(dataset, crl_in_process):
    shard(dataset, 1).unlink()
    (dataset / "shards" / "shard-00001.h5.tmp-0123456789ab").write_bytes(b"partial")
    flip_byte(shard(dataset, 0), 4000)
    report = check(dataset)
    assert report.problems == [
        "shard-00000.h5 is altered (its sha256 differs from the manifest)",
        "shard-00001.h5 is missing",
        "shard-00001.h5.tmp-0123456789ab is a partial shard left by an interrupted collection",
    ]
    result = crl_in_process("data", "check", dataset)
    assert result.returncode == 1
    assert "shard-00001.h5 is missing" in result.stderr and "3 problem(s)" in result.stderr


def test_shard_with_another_schema_version_is_named(dataset):
    path = shard(dataset, 0)
    with h5py.File(path, "a") as handle:
        handle.attrs["version"] = 7
    manifest = json.loads((dataset / "manifest.json").read_text())
    manifest["shards"][0].update(bytes=path.stat().st_size, sha256=sha256_of(path))
    (dataset / "manifest.json").write_text(json.dumps(manifest))
    assert check(dataset).problems == ["shard-00000.h5 has schema version 7, the manifest says 2"]


def test_reordered_rows_and_broken_pairing_are_named(dataset):
    path = shard(dataset, 0)
    with h5py.File(path, "a") as handle:
        step = handle["step"][:]
        step[[1, 2]] = step[[2, 1]]
        handle["step"][:] = step
        d_min = handle["d_min"][:]
        d_min[3, 1] += 0.5
        handle["d_min"][:] = d_min
    manifest = json.loads((dataset / "manifest.json").read_text())
    manifest["shards"][0].update(bytes=path.stat().st_size, sha256=sha256_of(path))
    (dataset / "manifest.json").write_text(json.dumps(manifest))
    assert check(dataset).problems == [
        "shard-00000.h5 steps do not count 0, 1, 2, ... within each UAV's episode",
        "shard-00000.h5 row 3: d_min does not match its depth frames",
    ]


def test_damaged_chunk_of_a_packed_file_is_caught_by_its_checksum(dataset, tmp_path):
    packed = pack(dataset, tmp_path / "paired.h5")
    with h5py.File(packed, "r") as handle:
        chunk = handle["depth"].id.get_chunk_info(0)
    flip_byte(packed, chunk.byte_offset + chunk.size // 2)
    (problem,) = check(packed).problems
    assert problem.startswith("paired.h5 cannot be read")


def test_future_schema_version_is_refused(dataset):
    manifest = json.loads((dataset / "manifest.json").read_text())
    (dataset / "manifest.json").write_text(json.dumps({**manifest, "version": 99}))
    with pytest.raises(UserError, match="schema version 99, newer than this crl reads"):
        open_dataset(dataset)
    with pytest.raises(UserError, match="version 99"):
        check(dataset)


def test_missing_folder_and_foreign_files_are_refused(tmp_path):
    with pytest.raises(UserError, match="does not exist"):
        info(tmp_path / "nothing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(UserError, match="no manifest.json"):
        info(tmp_path / "empty")
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(UserError, match="neither a dataset folder nor an HDF5 file"):
        info(tmp_path / "notes.txt")
    with h5py.File(tmp_path / "other.h5", "w") as handle:
        handle["x"] = [1, 2, 3]
    with pytest.raises(UserError, match="not a crl paired dataset"):
        info(tmp_path / "other.h5")


def test_info_summarises_the_dataset(smoke_dataset):
    summary = info(smoke_dataset)
    text = summary.describe()
    # depth is what compresses; on 45 rows the fixed HDF5 overhead can outweigh the rest (ratio ~1.0 overall)
    assert summary.manifest["rows"] > 0 and summary.depth_compression_ratio > 1
    for expected in ("rows ", "episodes     2 in 2 file(s)", "variants     cube, sphere", "image size   32 x 32",
                     "compression  gzip", "num_uavs: 2"):
        assert expected in text


def test_data_commands_on_a_good_dataset(smoke_dataset, tmp_path):
    from typer.testing import CliRunner

    from crl.cli import app

    runner = CliRunner()
    result = runner.invoke(app, ["data", "info", str(smoke_dataset)])
    assert result.exit_code == 0 and "variants     cube, sphere" in result.output
    result = runner.invoke(app, ["data", "check", str(smoke_dataset)])
    assert result.exit_code == 0 and "ok (2 file(s)" in result.output
    result = runner.invoke(app, ["data", "view", str(smoke_dataset), "--out", str(tmp_path / "pairs.png"),
                                 "--rows", "0,5"])
    assert result.exit_code == 0 and (tmp_path / "pairs.png").read_bytes()[:4] == b"\x89PNG"
    result = runner.invoke(app, ["data", "pack", str(smoke_dataset), str(tmp_path / "paired.h5")])
    assert result.exit_code == 0 and check(tmp_path / "paired.h5").ok
    result = runner.invoke(app, ["data", "info", str(tmp_path / "paired.h5")])
    assert result.exit_code == 0 and "(packed)" in result.output


@pytest.mark.parametrize("damage", ["none", "a flipped byte", "a shard missing", "statistics edited"])
def test_the_report_is_the_same_whatever_the_number_of_workers(dataset, damage):
    """Shards are checked in worker processes, their statistics merged in shard order: the same problems, in the same
    order, and stats.json verified as by one pass."""
    if damage == "a flipped byte":
        flip_byte(shard(dataset, 1), shard(dataset, 1).stat().st_size // 2)
    elif damage == "a shard missing":
        shard(dataset, 0).unlink()
    elif damage == "statistics edited":
        stats = json.loads((dataset / "stats.json").read_text())
        stats["rows"] += 1
        (dataset / "stats.json").write_text(json.dumps(stats))
    one, two = check(dataset, workers=1), check(dataset, workers=2)
    assert (one.problems, one.files_checked, one.rows_checked) == (two.problems, two.files_checked, two.rows_checked)
    assert one.ok == (damage == "none") \
        and one.files_checked == 2 - (damage != "none" and damage != "statistics edited")
