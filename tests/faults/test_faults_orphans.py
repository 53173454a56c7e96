"""No orphans: kill -9 of a multi-process command leaves none of its processes alive a few seconds later."""

from __future__ import annotations

import os
import signal
import time

import pytest

from .faults_helpers import alive, descendants, kill9, start_crl, wait_for


@pytest.mark.slow
def test_reproduce_stage_processes_end_with_a_killed_parent(tmp_path):
    """Case 10: the stage worker (~490 MB) and the resource tracker lived on minutes after kill -9."""
    parent = start_crl("reproduce", "--preset", "smoke", "--jobs", 2, "--out", tmp_path / "study", "--quiet")
    assert wait_for(lambda: len(descendants(parent.pid)) >= 2, timeout=120, process=parent)  # a stage and the tracker
    time.sleep(2)  # the stage under way, with whatever processes of its own it starts
    spawned = descendants(parent.pid)
    kill9(parent)
    assert wait_for(lambda: not alive(spawned), timeout=10), f"{alive(spawned)} outlived their parent"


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
