"""Crash safety: a real ``crl collect`` killed with SIGKILL, then SIGINT, then rerun, equals an
uninterrupted run; shard tasks are idempotent (what makes Ray retries safe)."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from crl.collect import collect
from crl.collect.runner import plan_shards
from crl.collect.worker import collect_shard
from crl.config import CollectConfig, build, to_dict
from crl.data import check
from crl.data.manifest import fingerprint

pytestmark = pytest.mark.slow  # end-to-end: `pytest -m 'not slow'` is the fast inner loop

EPISODES = 12  # stopped after 2 shards, then 2 more: enough left for the rerun to finish


def shard_digests(folder) -> list[tuple[str, str]]:
    manifest = json.loads((folder / "manifest.json").read_text())
    return [(entry["name"], entry["sha256"]) for entry in manifest["shards"]]


def complete_shards(folder) -> int:
    return len(list((folder / "shards").glob("shard-*.h5"))) if (folder / "shards").is_dir() else 0


def start_and_stop(command, folder, stop_signal, shards_before_stop) -> int:
    """Run ``command`` until ``shards_before_stop`` shards exist, then send ``stop_signal``."""
    # A shell may start us with SIGINT ignored, and children inherit that; Ctrl-C must reach this one.
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                               preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 60
    while complete_shards(folder) < shards_before_stop and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    os.kill(process.pid, stop_signal)
    return process.wait(timeout=30)


def test_killed_and_interrupted_runs_resume_to_the_uninterrupted_result(tmp_path):
    reference = tmp_path / "reference"
    collect(build(CollectConfig, "smoke", out=str(reference), episodes=EPISODES), show_progress=False)
    folder = tmp_path / "resumed"
    command = [sys.executable, "-m", "crl", "collect", "--preset", "smoke", "--episodes", str(EPISODES),
               "--out", str(folder)]

    assert start_and_stop(command, folder, signal.SIGKILL, 2) == -signal.SIGKILL
    after_kill = json.loads((folder / "manifest.json").read_text())
    assert not after_kill["complete"] and complete_shards(folder) < EPISODES

    assert start_and_stop(command, folder, signal.SIGINT, complete_shards(folder) + 2) == 130
    assert not list((folder / "shards").glob("*.tmp-*")), "Ctrl-C leaves no partial shard"
    assert complete_shards(folder) < EPISODES

    finish = subprocess.run(command, capture_output=True, text=True, timeout=120)
    assert finish.returncode == 0, finish.stderr
    assert "kept from before" in finish.stdout
    assert shard_digests(folder) == shard_digests(reference)
    # The dataset card too: made from the manifest and the data alone (but the folder's name and start time).
    assert (folder / "stats.json").read_bytes() == (reference / "stats.json").read_bytes()
    created = [json.loads((f / "manifest.json").read_text())["created"] for f in (folder, reference)]
    card = (folder / "README.md").read_text().replace(created[0], created[1]).replace(folder.name, reference.name)
    assert card == (reference / "README.md").read_text()
    assert check(folder).ok


def test_a_shard_task_run_twice_leaves_the_first_result(tmp_path):
    config = build(CollectConfig, "smoke", out=str(tmp_path / "paired"), episodes=1)
    (task,) = plan_shards(config, fingerprint(to_dict(config)))
    first = collect_shard(task)
    written = task.path.stat().st_mtime_ns
    again = collect_shard(task)
    assert again == first and task.path.stat().st_mtime_ns == written
