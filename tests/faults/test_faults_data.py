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


def flip_table_byte(path, name="reset_seed") -> None:
    """One flipped bit in the stored bytes of ``episodes/NAME``, the file's layout untouched."""
    with h5py.File(path, "r") as handle:
        dataset = handle[f"episodes/{name}"]
        offset = dataset.id.get_chunk_info(0).byte_offset if dataset.chunks else dataset.id.get_offset()
    with open(path, "r+b") as handle:
        handle.seek(offset)
        byte = handle.read(1)[0]
        handle.seek(offset)
        handle.write(bytes([byte ^ 0x01]))


def test_a_flipped_bit_in_the_episode_table_is_refused_by_every_reader(dataset):
    """Case 5: a flipped episodes/reset_seed passed info, view, pretrain and export (another Minari seed)."""
    from crl.data import PairedDepthDataset, iterate_episodes

    from .faults_helpers import one_error_line, run_crl

    shard = dataset / "shards" / "shard-00000.h5"
    flip_table_byte(shard)
    assert "shard-00000.h5 is altered (its sha256 differs from the manifest)" in check(dataset).problems
    with pytest.raises(OSError, match="episode table .reset_seed. fails its Fletcher-32 checksum"):
        list(iterate_episodes(dataset))
    with pytest.raises(OSError, match="fails its Fletcher-32 checksum"):
        PairedDepthDataset(dataset, 4)
    assert any("fails its Fletcher-32 checksum" in line for line in info(dataset).damaged)
    one_error_line(run_crl("data", "view", dataset, "--episode", "0", "--out", dataset.parent / "e.gif"),
                   "fails its Fletcher-32 checksum", str(shard), code=1)


@pytest.mark.parametrize("name, mask", [("goal", 0x01), ("depth", 0xFF)])
def test_a_flipped_letter_of_an_arrays_name_is_damaged_metadata(dataset, name, mask):
    """HDF5 does not checksum a group's name heap: ``goal`` read as ``foal`` was an array not there, skipped, and
    ``data info`` printed a smaller raw size with exit 0 (the injector's dense metadata sweep)."""
    from crl.data import PairedDepthDataset

    shard = dataset / "shards" / "shard-00000.h5"
    data = bytearray(shard.read_bytes())
    data[data.index(b"\x00" + name.encode() + b"\x00") + 1] ^= mask  # the root group's heap holds its names
    shard.write_bytes(bytes(data))
    with pytest.raises(OSError, match=r"its HDF5 metadata is damaged \(.* is missing\)"):
        PairedDepthDataset(dataset, 4)
    assert any("is missing" in line and shard.name in line for line in info(dataset).damaged)


def test_a_shard_whose_episode_table_has_no_checksum_still_reads(dataset):
    """Shards written before the table had Fletcher-32 open as before (the manifest's sha256 covers them)."""
    from crl.data import iterate_episodes
    from crl.data.shard import sha256_of

    shard = dataset / "shards" / "shard-00000.h5"
    with h5py.File(shard, "r+") as handle:
        for name in list(handle["episodes"]):
            values, attrs = handle["episodes"][name][()], dict(handle["episodes"][name].attrs)
            del handle["episodes"][name]
            handle["episodes"].create_dataset(name, data=values).attrs.update(attrs)
        assert not handle["episodes/reset_seed"].fletcher32
    edit_manifest(dataset, lambda m: m["shards"][0].update(bytes=shard.stat().st_size, sha256=sha256_of(shard)))
    assert check(dataset).ok, check(dataset).problems
    assert len(list(iterate_episodes(dataset))) == 4


def test_a_packed_file_without_its_content_checksum_fails_check(dataset, tmp_path, monkeypatch):
    """Case 8: pack wrote content_sha256 after the rename, so a kill between left a file check passed."""
    import os

    import crl.data.shard as shard

    real_replace, renamed = os.replace, []

    def replace(source, target):  # the packed file takes its name only with its digest inside
        with h5py.File(source, "r") as handle:
            renamed.append("content_sha256" in handle.attrs)
        real_replace(source, target)

    monkeypatch.setattr(shard.os, "replace", replace)
    packed = pack(dataset, tmp_path / "packed.h5")
    assert renamed == [True] and check(packed).ok
    with h5py.File(packed, "r+") as handle:
        del handle.attrs["content_sha256"]
    assert check(packed).problems == ["packed.h5 has no content_sha256 attribute, so its contents can't be "
                                      "verified; pack it again"]


def test_pack_deletes_what_a_killed_pack_left_and_refuses_one_under_way(dataset, tmp_path):
    """Minor: kill -9 during pack left `X.h5.tmp-*` beside the output, for good."""
    out = tmp_path / "packed.h5"
    killed = tmp_path / "packed.h5.tmp-0123456789ab"  # what a killed pack leaves: a file nobody has open
    killed.write_bytes(b"\x89HDF half a file")
    (tmp_path / "other.h5.tmp-0123456789ab").write_bytes(b"another output's")
    with h5py.File(tmp_path / "packed.h5.tmp-fedcba987654", "w"):  # HDF5 holds a flock on a file it writes
        with pytest.raises(UserError, match="is being packed by another process"):
            pack(dataset, out)
    (tmp_path / "packed.h5.tmp-fedcba987654").unlink()
    assert check(pack(dataset, out)).ok
    assert sorted(p.name for p in tmp_path.glob("*.tmp-*")) == ["other.h5.tmp-0123456789ab"]


def test_check_during_a_collect_says_it_is_in_progress(dataset):
    """Minor: a shard written before the manifest lists it was 'in shards/ but not in the manifest'."""
    from crl.locks import folder_lock

    edit_manifest(dataset, lambda m: m.update(shards=m["shards"][:1], complete=False))
    assert "is in shards/ but not in the manifest" in " ".join(check(dataset).problems)  # no collect holds it
    with folder_lock(dataset, "dataset folder"):  # as `crl collect` holds it while it writes
        problems = check(dataset).problems
    assert len(problems) == 1 and problems[0].startswith("collection in progress (pid ")
    assert problems[0].endswith("1 of 2 shards complete")


@pytest.mark.slow
def test_ctrl_c_while_data_check_workers_start_is_one_line_exit_130(smoke_dataset):
    """Ctrl-C reaches the whole process group; workers still importing (seconds) must not each print a
    KeyboardInterrupt traceback from inside an import, and the parent stops with one line."""
    import os
    import signal
    import subprocess

    from .faults_helpers import CRL, descendants, wait_for

    process = subprocess.Popen([*CRL, "data", "check", str(smoke_dataset), "--workers", "2"], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True, start_new_session=True,
                               preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        assert wait_for(lambda: len(descendants(process.pid)) >= 2, process=process)  # the workers, starting
        os.killpg(process.pid, signal.SIGINT)  # as a terminal's Ctrl-C does
        _, stderr = process.communicate(timeout=60)
    finally:
        process.kill()
    assert process.returncode == 130 and stderr.strip().splitlines() == [
        f"interrupted: {smoke_dataset} was only read, nothing changed"], stderr[-2000:]


def test_ctrl_c_during_pack_stops_it_and_leaves_no_file(smoke_dataset, tmp_path, monkeypatch):
    """Case: Ctrl-C during `crl data pack` was dropped in a weakref destructor and the pack ran to its end, exit 0.
    Ctrl-C (the flag its handler sets) stops it between episodes, and nothing is left under the output's name."""
    import sys

    from crl import interrupt

    pack_module = sys.modules["crl.data.pack"]  # the module (``crl.data.pack`` the name is its function)
    episodes = pack_module.iter_episodes

    read = []

    def interrupted_after_one(path):
        for episode in episodes(path):
            read.append(episode)
            if len(read) == 2:  # the second episode (the smoke dataset's second shard)
                interrupt._requested.set()  # what Ctrl-C does while the pack runs
            yield episode

    monkeypatch.setattr(pack_module, "iter_episodes", interrupted_after_one)
    with pytest.raises(KeyboardInterrupt):
        pack(smoke_dataset, tmp_path / "packed.h5")
    assert list(tmp_path.iterdir()) == [] and not interrupt._requested.is_set()


@pytest.mark.parametrize("source", ["other dataset", "same dataset"])
def test_a_swapped_shard_listed_with_its_own_sha256_is_refused_by_readers_and_pack(dataset, tmp_path, source):
    """Issue 35: such a shard was flagged by data check but read by pretrain and packed."""
    from crl.checksums import sha256_of
    from crl.collect import collect
    from crl.config import CollectConfig, build
    from crl.data.reader import PairedDepthDataset

    if source == "other dataset":  # the same settings but the seed: another collection's first shard
        other = tmp_path / "other"
        collect(build(CollectConfig, "smoke", out=str(other), seed=5), show_progress=False)
        swapped = other / "shards" / "shard-00000.h5"
    else:  # this dataset's second shard where its first should be
        swapped = dataset / "shards" / "shard-00001.h5"
    target = dataset / "shards" / "shard-00000.h5"
    shutil.copy(swapped, tmp_path / "swapped.h5")
    shutil.copy(tmp_path / "swapped.h5", target)

    def relist(manifest):
        entry = manifest["shards"][0]
        entry["sha256"] = sha256_of(target)
        entry["bytes"] = target.stat().st_size

    edit_manifest(dataset, relist)
    assert not check(dataset).ok
    with pytest.raises(UserError, match="is not the dataset's own shard; crl data check"):
        PairedDepthDataset(dataset)
    with pytest.raises(UserError, match="shard-00000.h5 of .* is not the dataset's own shard; run crl data check"):
        pack(dataset, tmp_path / "packed.h5")
    assert not (tmp_path / "packed.h5").exists()


@pytest.mark.parametrize("damage, message", [
    (lambda data: data + b"\xff\xfe bad \x80\n", "is not UTF-8 text (byte"),
    (lambda data: data.replace(b"license: unknown", b"license: [unclosed", 1), "front matter is not YAML"),
], ids=["not UTF-8", "front matter not YAML"])
def test_a_damaged_card_is_one_line_and_the_three_fields_it_advises_replace_it(dataset, damage, message):
    """Issue 35, 12a and 13e: a non-UTF-8 README ended `crl data card` in a UnicodeDecodeError traceback, and the
    advice to give --license, --author and --author-email brought the same error back."""
    from crl.data.card import CARD_NAME, CardFields, card

    path = dataset / CARD_NAME
    path.write_bytes(damage(path.read_bytes()))
    with pytest.raises(UserError) as error:
        card(dataset)
    assert message in str(error.value) and str(path) in str(error.value) and "\n" not in str(error.value)
    assert "--license ID --author NAME --author-email ADDRESS" in str(error.value)
    card(dataset, CardFields(license="cc-by-4.0", author="me", author_email="me@example.org"))
    assert "license: cc-by-4.0" in path.read_text()
