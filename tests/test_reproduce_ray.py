"""``crl reproduce --backend ray`` on a local Ray instance: each stage a Ray task, the same study as ``--jobs 2``.

Ray 2.x has no local mode, so this starts a small local instance (2 CPUs) and shuts it down again.
"""

import json
import subprocess
import sys

import pytest

from crl.run_files import STAGES_DIR, STUDY_JSON

pytestmark = pytest.mark.slow  # end-to-end: `pytest -m 'not slow'` is the fast inner loop

ray = pytest.importorskip("ray")


def reproduce(out, *args):
    """Ray gives its raylet a fixed 30 s to start; a machine busy with other jobs can miss that once."""
    command = [sys.executable, "-m", "crl", "reproduce", "--out", str(out), *args]
    result = subprocess.run(command, capture_output=True, text=True, timeout=1800)
    if result.returncode != 0 and "timed out during startup" in result.stderr:
        result = subprocess.run(command, capture_output=True, text=True, timeout=1800)  # finished stages are kept
    assert result.returncode == 0, result.stderr[-3000:]
    return result


def study_numbers(out):
    return json.loads((out / STUDY_JSON).read_text().replace(str(out), "<out>"))


@pytest.mark.timeout(1200)  # two smoke studies on Ray (the second skips every stage); --jobs 2's is shared
def test_ray_backend_gives_the_study_of_jobs_2(lean_study_on_two_jobs, tmp_path):
    on_ray, on_processes, lean = tmp_path / "ray", lean_study_on_two_jobs.out, lean_study_on_two_jobs.args
    quiet = reproduce(on_ray, *lean, "--backend", "ray", "--quiet")
    assert quiet.stdout == "" and "Ray instance" not in quiet.stderr, quiet.stderr  # Ray's start-up line is INFO
    assert study_numbers(on_ray) == study_numbers(on_processes)
    markers = sorted(p.name for p in (on_ray / STAGES_DIR).iterdir())
    assert markers == sorted(p.name for p in (on_processes / STAGES_DIR).iterdir()) and len(markers) >= 6
    again = reproduce(on_ray, *lean, "--backend", "ray").stdout  # every stage finished: skipped, report rewritten
    assert f"skipped {len(markers)} stage(s) finished before" in again
    assert study_numbers(on_ray) == study_numbers(on_processes)
