"""``--backend ray`` runs the same shard tasks; the files equal the process backend's.

Ray 2.x no longer has a local mode (``ray.init(local_mode=True)`` raises), so this starts a
small local Ray instance instead; it is skipped when ray is not installed.
"""

import json

import pytest

from crl.collect import collect
from crl.config import CollectConfig, build

pytestmark = pytest.mark.slow  # end-to-end: `pytest -m 'not slow'` is the fast inner loop

ray = pytest.importorskip("ray")


def shard_digests(folder):
    return [(s["name"], s["sha256"]) for s in json.loads((folder / "manifest.json").read_text())["shards"]]


def test_ray_backend_writes_the_same_shards_as_processes(tmp_path):
    on_ray = collect(build(CollectConfig, "smoke", out=str(tmp_path / "ray"), episodes=3, workers=2, backend="ray"),
                     show_progress=False)
    on_processes = collect(build(CollectConfig, "smoke", out=str(tmp_path / "process"), episodes=3),
                           show_progress=False)
    assert on_ray.rows == on_processes.rows > 0
    assert shard_digests(tmp_path / "ray") == shard_digests(tmp_path / "process")
    assert not ray.is_initialized(), "a Ray instance collect started is shut down again"
