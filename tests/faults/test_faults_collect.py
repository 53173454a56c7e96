"""Collection under faults: kills at any moment (the start-up window too), two writers, orphans,
full and read-only disks, huge requests. Every case ends in a dataset equal to an uninterrupted
run's, or in one line saying what to do."""

from __future__ import annotations

import errno
import json
import os
import random
import time

import pytest

from crl.collect import collect
from crl.config import CollectConfig, build
from crl.data import check
from crl.errors import UserError
from crl.locks import LOCK_NAME, folder_lock

from .faults_helpers import alive, descendants, kill9, one_error_line, run_crl, shard_digests, start_crl, wait_for

pytestmark = pytest.mark.xdist_group("test_faults_collect")  # its module fixtures are built once, on one worker

EPISODES = 6


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted smoke collection of EPISODES one-episode shards: what every resumed run must equal."""
    out = tmp_path_factory.mktemp("reference") / "data"
    collect(build(CollectConfig, "smoke", out=str(out), episodes=EPISODES), show_progress=False)
    return shard_digests(out)


def collect_args(out, *extra):
    return ["collect", "--preset", "smoke", "--episodes", EPISODES, "--set", "episodes_per_shard=1",
            "--out", out, *extra]


def test_start_up_window_leftovers_are_accepted_by_a_rerun_and_by_overwrite(tmp_path, reference):
    """What a kill before the first manifest leaves (the lock file, an empty shards/, a partial manifest)."""
    for overwrite in (False, True):
        out = tmp_path / f"window-{overwrite}"
        (out / "shards").mkdir(parents=True)
        (out / LOCK_NAME).write_text("pid 1: crl collect\n")
        (out / "manifest.json.tmp-123").write_text("{")
        collect(build(CollectConfig, "smoke", out=str(out), episodes=EPISODES, overwrite=overwrite),
                show_progress=False)
        assert shard_digests(out) == reference
        assert not list(out.glob("manifest.json.tmp-*"))


def test_a_folder_of_other_files_is_still_refused(tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("not a dataset")
    with pytest.raises(UserError, match="holds files but no manifest.json"):
        collect(build(CollectConfig, "smoke", out=str(out), overwrite=True), show_progress=False)
    assert (out / "notes.txt").exists()


def test_a_second_writer_is_refused_before_it_touches_anything(tmp_path):
    out = tmp_path / "held"
    out.mkdir()
    partial = out / "shards" / "shard-00000.h5.tmp-abc"
    partial.parent.mkdir()
    partial.write_bytes(b"the first writer's partial shard")
    with folder_lock(out, "dataset folder"):
        with pytest.raises(UserError, match="being written by another crl process"):
            collect(build(CollectConfig, "smoke", out=str(out), overwrite=True), show_progress=False)
    assert partial.read_bytes() == b"the first writer's partial shard"


def test_full_disk_is_one_line_and_the_rerun_resumes(tmp_path, reference, monkeypatch):
    """ENOSPC at the shard write (a mocked OSError where Python writes the file)."""
    import crl.data.shard as shard

    written = []
    real_open = open

    def open_or_fail(path, mode="r", *args, **kwargs):
        if "w" in mode and shard.TEMP_MARK in str(path):
            written.append(path)
            if len(written) > 2:
                raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return real_open(path, mode, *args, **kwargs)

    monkeypatch.setattr(shard, "open", open_or_fail, raising=False)
    out = tmp_path / "full"
    cfg = build(CollectConfig, "smoke", out=str(out), episodes=EPISODES)
    with pytest.raises(UserError, match="no space left writing") as error:
        collect(cfg, show_progress=False)
    assert "\n" not in str(error.value) and "rerun the same command" in str(error.value)
    assert not list((out / "shards").glob("*.tmp-*"))
    monkeypatch.undo()
    collect(cfg, show_progress=False)
    assert shard_digests(out) == reference


def test_a_complete_dataset_on_read_only_media_is_read_without_writing(tmp_path, reference, monkeypatch):
    import crl.collect.runner as runner
    import crl.locks as locks

    out = tmp_path / "media"
    cfg = build(CollectConfig, "smoke", out=str(out), episodes=EPISODES)
    collect(cfg, show_progress=False)
    before = (out / "manifest.json").read_bytes()
    real_os_open = os.open

    def read_only_open(path, flags, *args):
        if flags & (os.O_WRONLY | os.O_RDWR | os.O_CREAT):
            raise OSError(errno.EROFS, "Read-only file system", str(path))
        return real_os_open(path, flags, *args)

    monkeypatch.setattr(locks.os, "open", read_only_open)
    monkeypatch.setattr(runner, "save_manifest", lambda *a: pytest.fail("a complete dataset was rewritten"))
    result = collect(cfg, show_progress=False)
    assert result.shards_skipped == EPISODES and result.shards_written == 0
    assert (out / "manifest.json").read_bytes() == before
    with pytest.raises(UserError, match="read-only"):
        collect(build(CollectConfig, "smoke", out=str(out), episodes=EPISODES + 1, overwrite=True), show_progress=False)


def test_huge_episode_counts_are_refused_at_once():
    started = time.perf_counter()
    with pytest.raises(UserError, match="episodes 100000000 is out of range"):
        build(CollectConfig, "smoke", episodes=100_000_000)
    # a refusal, not a hang (the hang was minutes); generous for a loaded machine
    assert time.perf_counter() - started < 10.0


@pytest.mark.skipif(os.geteuid() != 0, reason="mounting a small tmpfs needs root")
def test_a_real_full_disk_exits_1_with_one_line(tmp_path):
    import subprocess

    mount = tmp_path / "small"
    mount.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=200k", "tmpfs", str(mount)]).returncode != 0:
        pytest.skip("can't mount a tmpfs here")
    try:
        result = run_crl(*collect_args(mount / "data", "--quiet"))  # no progress lines: the error line alone
        one_error_line(result, "no space left writing", "rerun the same command to resume", code=1)
        assert check(mount / "data").problems[0].startswith("collection unfinished")
    finally:
        subprocess.run(["umount", str(mount)])


# ---------------------------------------------------------------- real processes, kill -9


@pytest.mark.slow
def test_kill_9_at_random_moments_then_rerun_equals_the_uninterrupted_run(tmp_path, reference):
    """Kills right after shards/ appears (the start-up window), right after the manifest, and at random times."""
    out = tmp_path / "killed"
    moments = [lambda: (out / "shards").is_dir(), lambda: (out / "manifest.json").is_file()]
    rng = random.Random(16)
    for moment in moments + [None, None]:
        process = start_crl(*collect_args(out))
        if moment is None:
            time.sleep(rng.uniform(0.5, 4.0))
        else:
            wait_for(moment, process=process)
        kill9(process)
        if (out / "manifest.json").is_file() and json.loads((out / "manifest.json").read_text())["complete"]:
            break
    finish = run_crl(*collect_args(out))
    assert finish.returncode == 0, finish.stderr
    assert shard_digests(out) == reference and check(out).ok
    process = start_crl(*collect_args(out))
    wait_for(lambda: (out / "shards").is_dir(), process=process)
    kill9(process)
    again = run_crl(*collect_args(out, "--overwrite"))
    assert again.returncode == 0, again.stderr
    assert shard_digests(out) == reference


@pytest.mark.slow
def test_two_concurrent_collects_one_is_refused_the_other_finishes(tmp_path):
    out = tmp_path / "shared"
    first = start_crl("collect", "--preset", "smoke", "--episodes", 100, "--set", "episodes_per_shard=1", "--out", out)
    assert wait_for(lambda: list((out / "shards").glob("*.tmp-*")), process=first)
    for extra in ([], ["--overwrite"], ["--seed", "5"]):  # the same run, a restart, other settings
        second = run_crl(*collect_args(out, *extra))
        one_error_line(second, "being written by another crl process", f"pid {first.pid}")
        assert first.poll() is None, "the second collect must not disturb the first"
    assert first.wait(timeout=120) == 0
    assert check(out).ok and json.loads((out / "manifest.json").read_text())["complete"]


@pytest.mark.slow
def test_workers_and_resource_tracker_end_with_a_killed_parent(tmp_path):
    out = tmp_path / "orphans"
    parent = start_crl("collect", "--preset", "smoke", "--episodes", 400, "--set", "episodes_per_shard=2",
                       "--workers", 2, "--out", out)
    assert wait_for(lambda: len(descendants(parent.pid)) >= 3, process=parent)  # two workers and the resource tracker
    spawned = descendants(parent.pid)
    kill9(parent)
    assert wait_for(lambda: not alive(spawned), timeout=10), "workers outlived their parent"


def test_a_stage_holds_its_folder_from_its_first_write_to_its_end(tmp_path):
    """``held_from_first_write``, the one home of the pretrain, finetune and evaluate locks: nothing is locked
    while a stage only reads, the lock is taken once however often the stage says it writes, and released at its
    end, whatever ends it."""
    from crl.locks import held_from_first_write, lock_holder

    folder = tmp_path / "run"
    entered = []

    def lock():
        entered.append(1)
        return folder_lock(folder, "test folder")

    with pytest.raises(RuntimeError):
        with held_from_first_write(lock) as lock_out:
            assert not entered and lock_holder(folder) is None  # reading: nobody waits on, or takes, the folder
            lock_out()
            lock_out()
            assert len(entered) == 1 and lock_holder(folder) is not None
            raise RuntimeError("the stage failed")
    assert lock_holder(folder) is None
