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


def _stat_fields(pid: int) -> list[str]:
    """``/proc/PID/stat`` after the command name: state, parent pid, ...; empty once the process is gone."""
    try:
        return open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return []


def descendants(pid: int) -> list[int]:
    """Every process below ``pid`` now: its children, theirs, and so on."""
    parents = {}
    for entry in os.listdir("/proc"):
        fields = _stat_fields(int(entry)) if entry.isdigit() else []
        if len(fields) > 1:
            parents[int(entry)] = int(fields[1])
    found, frontier = [], [pid]
    while frontier:
        below = [child for child, parent in parents.items() if parent in frontier]
        found += below
        frontier = below
    return found


def alive(pids: list[int]) -> list[int]:
    """Those of ``pids`` still running (a zombie has ended)."""
    return [pid for pid in pids if _stat_fields(pid)[:1] not in ([], ["Z"])]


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


def invoke(*args) -> subprocess.CompletedProcess:
    """``crl ARGS`` run by crl's own entry point in this process (no interpreter start-up), its exit code and
    streams as a subprocess's; an exception the entry point lets through is exit code "traceback", its text on
    stderr."""
    import contextlib
    import io
    import traceback

    from crl.cli import main

    stdout, stderr = io.StringIO(), io.StringIO()
    argv, sys.argv = sys.argv, ["crl", *map(str, args)]
    try:
        with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
            try:
                main()
                code = 0
            except SystemExit as exit_:
                code = exit_.code if isinstance(exit_.code, int) else 1
            except Exception:  # noqa: BLE001 - what a user would see as a traceback
                code = "traceback"
                stderr.write(traceback.format_exc())
    finally:
        sys.argv = argv
    return subprocess.CompletedProcess(args, code, stdout.getvalue(), stderr.getvalue())
