"""No orphans: kill -9 of a multi-process command leaves none of its processes alive a few seconds later."""

from __future__ import annotations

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
