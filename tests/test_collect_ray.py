"""``--backend ray`` runs the same shard tasks; the files equal the process backend's.

Ray 2.x no longer has a local mode (``ray.init(local_mode=True)`` raises), so this starts a
small local Ray instance instead. Ray is in the dev install, so CI runs it (skipped only where
ray is not installed).
"""

import json

import pytest

from crl.collect import collect
from crl.config import CollectConfig, build

pytestmark = pytest.mark.slow  # end-to-end: `pytest -m 'not slow'` is the fast inner loop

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
