"""``--backend ray`` gives the process backend's results: ``crl collect``'s shards byte for byte, and ``crl reproduce``
(each stage a Ray task) the study of ``--jobs 2``. One file, so that the two local Ray instances never run at once
under the suite's two workers.

Ray 2.x no longer has a local mode (``ray.init(local_mode=True)`` raises), so each test starts a small local Ray
instance (2 CPUs) and shuts it down again. Ray is in the dev install, so CI runs them (skipped only where ray is
not installed).
"""

import json
import subprocess
import sys

import pytest

from crl.collect import collect
from crl.config import CollectConfig, build
from crl.run_files import STAGES_DIR, STUDY_JSON

# end-to-end: `pytest -m 'not slow'` is the fast inner loop
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("studies")]

ray = pytest.importorskip("ray")


def shard_digests(folder):
    return [(s["name"], s["sha256"]) for s in json.loads((folder / "manifest.json").read_text())["shards"]]


def collect_on_ray(config):
    """Ray gives its raylet a fixed 30 s to start; a machine busy with other jobs can miss that once."""
    try:
        return collect(config, show_progress=False)
    except Exception as error:
        if "timed out during startup" not in str(error):
            raise
        return collect(config, show_progress=False)  # complete shards are kept; the rest is written again


def test_ray_backend_writes_the_same_shards_as_processes(tmp_path):
    on_ray = collect_on_ray(build(CollectConfig, "smoke", out=str(tmp_path / "ray"), episodes=3, workers=2,
                                  backend="ray"))
    on_processes = collect(build(CollectConfig, "smoke", out=str(tmp_path / "process"), episodes=3),
                           show_progress=False)
    assert on_ray.rows == on_processes.rows > 0
    assert shard_digests(tmp_path / "ray") == shard_digests(tmp_path / "process")
    for name, _ in shard_digests(tmp_path / "ray"):
        assert (tmp_path / "ray/shards" / name).read_bytes() == (tmp_path / "process/shards" / name).read_bytes()
    assert not ray.is_initialized(), "a Ray instance collect started is shut down again"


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
