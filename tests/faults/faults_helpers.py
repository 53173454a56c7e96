"""Shared by the fault tests: running crl as a subprocess, killing it at chosen moments, comparing results."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

CRL = [sys.executable, "-m", "crl"]


def run_crl(*args, timeout: float = 180) -> subprocess.CompletedProcess:
    return subprocess.run([*CRL, *map(str, args)], capture_output=True, text=True, timeout=timeout)


def start_crl(*args) -> subprocess.Popen:
    return subprocess.Popen([*CRL, *map(str, args)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def wait_for(condition, timeout: float = 60, process: subprocess.Popen | None = None) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        if process is not None and process.poll() is not None:
            return False
        time.sleep(0.005)
    return False


def kill9(process: subprocess.Popen) -> int:
    if process.poll() is None:
        os.kill(process.pid, signal.SIGKILL)
    return process.wait(timeout=30)


def shard_digests(folder: Path) -> list[tuple[str, str]]:
    manifest = json.loads((Path(folder) / "manifest.json").read_text())
    return [(entry["name"], entry["sha256"]) for entry in manifest["shards"]]


def one_error_line(result: subprocess.CompletedProcess, *fragments: str, code: int = 2) -> str:
    """The result failed with exit ``code`` and exactly one line on stderr holding every fragment."""
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert result.returncode == code, (result.returncode, result.stderr[-2000:])
    assert len(lines) == 1, result.stderr[-2000:]
    for fragment in fragments:
        assert fragment in lines[0], lines[0]
    return lines[0]
