"""No orphans: kill -9 of a multi-process command leaves none of its processes alive a few seconds later."""

from __future__ import annotations

import os
import signal
import time

import pytest

from .faults_helpers import alive, descendants, kill9, start_crl, wait_for


def survivors(pids: list[int], folder) -> list[int]:
    """Of ``pids`` (the processes below the killed one) and any process whose command line names ``folder``, those
    still running: a child that was started after the scan, or re-parented, is caught by its arguments."""
    named = []
    for entry in filter(str.isdigit, os.listdir("/proc")):
        try:
            if str(folder).encode() in open(f"/proc/{entry}/cmdline", "rb").read():
                named.append(int(entry))
        except OSError:
            pass
    return alive(sorted(set(pids) | set(named)))


KILL_MATRIX = {
    "collect --workers 2": (("collect", "--preset", "smoke", "--episodes", 6, "--workers", 2, "--out", "{out}"), 2),
    "evaluate --workers 2": (("evaluate", "--preset", "smoke", "--policy", "scripted", "--episodes", 4, "--workers", 2,
                              "--out", "{out}"), 2),
    "reproduce --jobs 2": (("reproduce", "--preset", "smoke", "--jobs", 2, "--out", "{out}", "--quiet"), 2),
}
"""Each multi-process command, and how many processes it has below it once under way (workers, or a stage and
multiprocessing's resource tracker). Case 10 was the reproduce row: its stage worker (~490 MB) and the resource
tracker lived on minutes after kill -9. A DDP pretrain's ranks: test_ddp_ranks_end_with_a_killed_rank_0."""


@pytest.mark.slow
@pytest.mark.parametrize("command", list(KILL_MATRIX))
def test_kill_9_of_a_multi_process_command_leaves_no_survivor(command, tmp_path):
    args, spawned_count = KILL_MATRIX[command]
    out = tmp_path / "out"
    parent = start_crl(*(str(a).format(out=out) for a in args))
    spawned = []
    try:
        assert wait_for(lambda: len(descendants(parent.pid)) >= spawned_count, timeout=120, process=parent)
        time.sleep(2)  # under way, with whatever processes of their own the workers start
        spawned = descendants(parent.pid)
        kill9(parent)
        time.sleep(3)  # a few seconds: each must end with its parent, not when its work is done
        assert wait_for(lambda: not survivors(spawned, tmp_path), timeout=10), \
            f"{survivors(spawned, tmp_path)} outlived their parent"
    finally:
        kill9(parent)
        for pid in survivors(spawned, tmp_path):
            os.kill(pid, signal.SIGKILL)


def secondary_ranks(pid: int) -> list[int]:
    """The processes below ``pid`` that a distributed launch started as rank > 0 (their environment says so)."""
    def rank(child: int) -> str:
        try:
            environment = open(f"/proc/{child}/environ", "rb").read().split(b"\0")
        except OSError:
            return ""
        return next((v.decode() for k, _, v in (e.partition(b"=") for e in environment) if k == b"LOCAL_RANK"), "")

    return [child for child in descendants(pid) if rank(child) not in ("", "0")]


@pytest.mark.slow
def test_ddp_ranks_end_with_a_killed_rank_0(smoke_dataset, tmp_path):
    """Case 11: rank 1 of a DDP pretrain lived on after kill -9 of rank 0 (it was starting, then waited for rank 0's
    rendezvous). Lightning starts it as a child of rank 0; it now ends with it, from its first model on."""
    parent = start_crl("pretrain", smoke_dataset, "--preset", "smoke", "--out", tmp_path / "run", "--set", "devices=2",
                       "--set", "strategy=ddp", "--set", "accelerator=cpu", "--set", "max_epochs=100000", "--quiet")
    ranks = []
    try:
        assert wait_for(lambda: secondary_ranks(parent.pid), timeout=120, process=parent), "no rank 1 started"
        ranks = secondary_ranks(parent.pid)
        kill9(parent)
        # rank 1 ends once its imports are done (about 2 s on an idle machine); before, it waited 30 minutes
        assert wait_for(lambda: not alive(ranks), timeout=30), f"{alive(ranks)} outlived rank 0"
    finally:
        kill9(parent)
        for pid in alive(ranks):
            os.kill(pid, signal.SIGKILL)
