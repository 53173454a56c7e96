"""``data check`` / ``data info`` / readers on malformed manifests, missing, truncated, edited and
altered files: check names the problem, info and readers refuse in one line, nothing crashes."""

from __future__ import annotations

import json
import shutil

import h5py
import numpy as np
import pytest

from crl.data import check, info, open_dataset, pack
from crl.errors import UserError


@pytest.fixture
def dataset(smoke_dataset, tmp_path):
    copy = tmp_path / "paired"
    shutil.copytree(smoke_dataset, copy)
    return copy


def edit_manifest(folder, change) -> None:
    path = folder / "manifest.json"
    manifest = json.loads(path.read_text())
    change(manifest)
    path.write_text(json.dumps(manifest))


MALFORMED = {
    "shards is text": (lambda m: m.update(shards="abc"), "manifest shards 'abc' is not a list"),
    "entry without name": (lambda m: m["shards"][0].pop("name"), "manifest shards[0] has no valid name"),
    "rows is text": (lambda m: m.update(rows="lots"), "manifest rows 'lots' is not a count"),
    "no seeds": (lambda m: m.pop("seeds"), "manifest lacks seeds"),
    "entry is a number": (lambda m: m["shards"].__setitem__(0, 7), "manifest shards[0] 7 is not a shard entry"),
    "name escapes shards/": (lambda m: m["shards"][0].update(name="../../etc/passwd"), "has no valid name"),
}


@pytest.mark.parametrize("case", list(MALFORMED))
def test_malformed_manifests_are_named_by_check_and_refused_by_info_and_readers(dataset, case):
    change, message = MALFORMED[case]
    edit_manifest(dataset, change)
    report = check(dataset)
    assert not report.ok and any(message in problem for problem in report.problems), report.problems
    for reader in (info, open_dataset):
        with pytest.raises(UserError, match="run crl data check") as error:
            reader(dataset)
        assert "\n" not in str(error.value)


def test_info_does_not_call_a_dataset_with_a_missing_or_truncated_shard_complete(dataset):
    shard = dataset / "shards" / "shard-00001.h5"
    data = shard.read_bytes()
    shard.write_bytes(data[: len(data) // 2])
    described = info(dataset).describe()
    assert "status       damaged: shard-00001.h5 has" in described and "complete" not in described.split("\n")[2]
    shard.unlink()
    assert "damaged: shard-00001.h5 is missing" in info(dataset).describe()
    with pytest.raises(UserError, match="shard-00001.h5 of dataset .* is damaged"):
        open_dataset(dataset)


def test_check_recomputes_the_config_fingerprint(dataset):
    edit_manifest(dataset, lambda m: m["config"]["sim"].update(stack=2))
    assert any("does not match its fingerprint" in p for p in check(dataset).problems)
    with pytest.raises(UserError, match="does not match its fingerprint"):  # pretrain opens datasets this way
        open_dataset(dataset)


def test_check_names_a_shard_whose_config_attribute_was_edited(dataset):
    """Even with the manifest's size and sha256 brought up to date, the edited settings show."""
    from crl.data.shard import sha256_of

    path = dataset / "shards" / "shard-00000.h5"
    with h5py.File(path, "r+") as handle:
        config = json.loads(handle.attrs["config"])
        config["sim"]["stack"] = 2
        handle.attrs["config"] = json.dumps(config)
    edit_manifest(dataset, lambda m: m["shards"][0].update(bytes=path.stat().st_size, sha256=sha256_of(path)))
    assert check(dataset).problems == ["shard-00000.h5 config attribute does not match its fingerprint "
                                       "(its settings were edited)"]


def test_a_packed_file_carries_a_content_checksum_that_check_verifies(dataset, tmp_path):
    packed = pack(dataset, tmp_path / "packed.h5")
    assert check(packed).ok
    with h5py.File(packed, "r+") as handle:  # a value changed inside the file, layout and chunk checksums intact
        reward = handle["reward"][:]
        handle["reward"][0] = np.float32(reward[0] + 1.0)
    assert any("content_sha256" in p for p in check(packed).problems)
