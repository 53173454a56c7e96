"""The 17 fault cases of issue 25 and 22 of issue 35 (18-39), rerun against a crl source tree: one row each.

Each case is run as the issue describes it, through ``python -m crl`` with ``PYTHONPATH=SRC/src`` (so one venv
serves any tree), at the smoke preset on tiny real artifacts that the tree under test makes itself: a dataset
(``crl collect``), an encoder run (``crl pretrain``) and a policy run (``crl finetune``), made once and copied where
a case damages them. One row per case: its number and name, the exit code, the last line crl printed (stderr
when it failed, else stdout; the work folder written as ``W``), the effect the issue is about (a user's file
kept or deleted, survivors of a kill, ...) and whether the fault is gone (held) or still there (failed).

Case 12 (an alias bomb) runs under a time limit so that a tree that hangs on it does not hang this script; cases
10 and 11 (kill -9 of ``reproduce --jobs 2`` and of a two-rank DDP pretrain on CPU, gloo) scan for survivors 10 s
and, where some are left, 30 s after the kill, then kill them: every command here runs in its own process group,
and only those groups and the processes that name the work folder are ever killed. Cases 15 and 36 mount a tmpfs
of 64 and 256 KiB, case 38 makes a file immutable (chattr +i): root only, the row says so otherwise.

    nice -n 10 python benchmarks/probe_faults.py --src /work/before25 --json before.json
    nice -n 10 python benchmarks/probe_faults.py --src /work/main --json after.json
    python benchmarks/probe_faults.py --table before.json after.json   # the Markdown table of both
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import h5py

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository's tests: the fault suite's helpers
from tests.faults.faults_helpers import alive, descendants, wait_for  # noqa: E402
from tests.faults.test_faults_data import flip_table_byte  # noqa: E402  (one flipped bit of episodes/reset_seed)

LINE_WIDTH = 120
BOMB_TIMEOUT_S = 20
COMMAND_TIMEOUT_S = 600


@dataclass
class Outcome:
    """One case's row: what crl said and did, and whether the fault the issue names is gone."""

    number: int
    name: str
    exit: str
    line: str
    effect: str
    held: bool
    seconds: float = 0.0  # the case's wall time, its set-up included


@dataclass
class Ran:
    code: int | str  # "timeout" when the limit killed it
    stdout: str
    stderr: str
    seconds: float

    def last_line(self, work: Path) -> str:
        """The last line a user reads: stderr's when the command failed, stdout's when it succeeded."""
        first, second = (self.stdout, self.stderr) if self.code == 0 else (self.stderr, self.stdout)
        lines = [line.strip() for line in (first or second).splitlines() if line.strip()]
        line = lines[-1].replace(str(work), "W") if lines else "(nothing printed)"
        return line if len(line) <= LINE_WIDTH else line[: LINE_WIDTH - 3] + "..."

    @property
    def traceback_lines(self) -> int:
        text = self.stderr
        return len(text[text.index("Traceback"):].splitlines()) if "Traceback" in text else 0

    @property
    def said(self) -> str:
        """How much it said on stderr: a traceback's length, else its lines."""
        lines = self.traceback_lines
        return f"a traceback of {lines} lines" if lines else f"{len(self.stderr.strip().splitlines())} line(s)"


class Crl:
    """Runs the crl of one source tree, each command in its own process group, in the work folder."""

    def __init__(self, src: Path, work: Path):
        self.work = work
        self.env = {**os.environ, "PYTHONPATH": str(src / "src"), "COLUMNS": "200", "NO_COLOR": "1"}

    def command(self, *args) -> list[str]:
        return [sys.executable, "-m", "crl", *map(str, args)]

    def start(self, *args, cwd: Path | None = None, env: dict | None = None,
              log: Path | None = None) -> subprocess.Popen:
        """A command under way: with ``log``, its output goes there (nothing reads a pipe while it runs)."""
        streams = dict(stdout=subprocess.PIPE, stderr=subprocess.PIPE) if log is None else dict(
            stdout=log.open("w"), stderr=subprocess.STDOUT)
        return subprocess.Popen(self.command(*args), cwd=cwd or self.work, env=env or self.env, text=True,
                                start_new_session=True, **streams)

    def run(self, *args, cwd: Path | None = None, env: dict | None = None,
            timeout: float = COMMAND_TIMEOUT_S) -> Ran:
        start = time.monotonic()
        process = self.start(*args, cwd=cwd, env=env)
        try:
            stdout, stderr = process.communicate(timeout=timeout)
            code = process.returncode
        except subprocess.TimeoutExpired:
            kill_group(process)
            stdout, stderr = process.communicate()
            code = "timeout"
        kill_group(process)  # whatever it left in its group
        return Ran(code, stdout, stderr, time.monotonic() - start)

    def row(self, number: int, name: str, ran: Ran, effect: str, held: bool) -> Outcome:
        return Outcome(number, name, str(ran.code), ran.last_line(self.work), effect, held)


def kill_group(process: subprocess.Popen) -> None:
    """SIGKILL to the process group this script started ``process`` in (its own session), if any is left."""
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(process.pid, signal.SIGKILL)


# --- processes ------------------------------------------------------------------------------------------------

def naming(folder: Path) -> list[int]:
    """Processes whose command line names ``folder``: a child re-parented to 1 is still found by its arguments."""
    found = []
    for entry in filter(str.isdigit, os.listdir("/proc")):
        with contextlib.suppress(OSError):
            if str(folder).encode() in Path(f"/proc/{entry}/cmdline").read_bytes():
                found.append(int(entry))
    return found


def environment_value(pid: int, key: str) -> str:
    with contextlib.suppress(OSError):
        for entry in Path(f"/proc/{pid}/environ").read_bytes().split(b"\0"):
            name, _, value = entry.partition(b"=")
            if name == key.encode():
                return value.decode()
    return ""


def survivors_after_kill(process: subprocess.Popen, spawned: list[int], folder: Path,
                         what: str = "processes") -> tuple[str, bool]:
    """kill -9 ``process``, then count which of ``spawned`` (and of the processes naming ``folder``) live on 10 s
    later and, if any, 30 s later; kill those that do. Returns the effect and whether none survived 10 s."""
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    killed_at = time.monotonic()
    counts = []
    for after in (10, 30):
        time.sleep(max(0.0, killed_at + after - time.monotonic()))
        left = alive(set(spawned) | set(naming(folder)))
        counts.append(f"{len(left)} after {after} s" + (f" ({kinds(left)})" if left and after == 10 else ""))
        if not left:
            break
    for pid in alive(set(spawned) | set(naming(folder))):
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    kill_group(process)
    return f"of {len(spawned)} {what}: " + ", ".join(counts), counts[0].startswith("0 ")


def kinds(pids: list[int]) -> str:
    """What the processes are, by their command lines: '1 resource tracker, 1 spawned worker'."""
    names = []
    for pid in pids:
        with contextlib.suppress(OSError):
            command = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            names.append("resource tracker" if "resource_tracker" in command else
                         "spawned worker" if "spawn_main" in command else
                         "rank > 0" if environment_value(pid, "LOCAL_RANK") not in ("", "0") else "other")
    return ", ".join(f"{names.count(name)} {name}{'s' * (names.count(name) > 1)}" for name in sorted(set(names)))


# --- artifacts ------------------------------------------------------------------------------------------------

@dataclass
class Artifacts:
    data: Path
    run: Path
    policy_run: Path
    problems: list[str]


def make_artifacts(crl: Crl) -> Artifacts:
    """A smoke dataset, encoder run and policy run, made once by the tree under test."""
    base = crl.work / "artifacts"
    artifacts = Artifacts(base / "data", base / "run", base / "policy_run", [])
    steps = [("collect", "--preset", "smoke", "--out", artifacts.data, "-q"),
             ("pretrain", artifacts.data, "--preset", "smoke", "--out", artifacts.run, "-q"),
             ("finetune", "--preset", "smoke", "--encoder", artifacts.run / "encoder.pt", "--out", artifacts.policy_run,
              "-q", "--no-progress")]
    for step in steps:
        ran = crl.run(*step)
        print(f"  made {step[0]} artifact: exit {ran.code} in {ran.seconds:.0f} s", flush=True)
        if ran.code != 0:
            artifacts.problems.append(f"{step[0]} exit {ran.code}: {ran.last_line(crl.work)}")
    return artifacts


def fresh(crl: Crl, name: str) -> Path:
    folder = crl.work / name
    folder.mkdir()
    return folder


def contents(path: Path) -> bytes | None:
    return path.read_bytes() if path.is_file() else None


def last_logged(log: Path) -> str:
    lines = [line.strip() for line in log.read_text(errors="replace").splitlines() if line.strip()]
    return (lines[-1] if lines else "(nothing printed)")[:LINE_WIDTH]


# --- the cases ------------------------------------------------------------------------------------------------

def case_1(crl: Crl, artifacts: Artifacts) -> Outcome:
    out = fresh(crl, "c1")
    (out / "notes.txt").write_text("mine")
    (out / "metrics.json").write_text(json.dumps({"figures": ["notes.txt"], "by": "another tool"}))
    ran = crl.run("evaluate", "--policy", "scripted", "--suite", "shapes", "--episodes", 1, "--out", out)
    kept = (out / "notes.txt").is_file()
    return crl.row(1, "evaluate deletes a file a foreign metrics.json names", ran,
                   "notes.txt kept" if kept else "notes.txt deleted", kept)


def case_2(crl: Crl, artifacts: Artifacts) -> Outcome:
    out = fresh(crl, "c2")
    mine = {"table.md": "| my | table |", "trials.csv": "a,b\n1,2\n", "trajectories.png": "not crl's figure"}
    for name, text in mine.items():
        (out / name).write_text(text)
    ran = crl.run("evaluate", "--policy", "scripted", "--episodes", 1, "--out", out)
    replaced = [name for name, text in mine.items() if contents(out / name) != text.encode()]
    effect = f"{len(replaced)} of {len(mine)} user files replaced" + (f" ({', '.join(replaced)})" if replaced else "")
    return crl.row(2, "evaluate overwrites a user's table.md, trials.csv, trajectories.png", ran, effect, not replaced)


def case_3(crl: Crl, artifacts: Artifacts) -> Outcome:
    out = fresh(crl, "c3")
    (out / "mine.png").write_bytes(b"my own picture")
    ran = crl.run("data", "view", artifacts.data, "--out", out / "mine.png")
    kept = contents(out / "mine.png") == b"my own picture"
    return crl.row(3, "data view --out replaces an existing file", ran,
                   "mine.png kept" if kept else "mine.png replaced", kept)


def case_4(crl: Crl, artifacts: Artifacts) -> Outcome:
    """probe while a resumed pretrain holds the run folder: it waits for the pretrain's own pid in the lock file."""
    folder = fresh(crl, "c4")
    run = folder / "run"
    shutil.copytree(artifacts.run, run)
    log = folder / "pretrain.log"
    writer = crl.start("pretrain", artifacts.data, "--preset", "smoke", "--out", run, "--resume", "last",
                       "--max-epochs", 100000, "--max-steps", -1, "-q", log=log)
    try:
        holding = wait_for(lambda: f"pid {writer.pid}" in (contents(run / ".crl-lock") or b"").decode(errors="replace"),
                           timeout=180, process=writer)
        if not holding:
            return Outcome(4, "probe takes no lock during pretrain --resume", str(writer.poll()), last_logged(log),
                           "the resumed pretrain never held its run folder, case not run", False)
        ran = crl.run("probe", run / "encoder.pt", artifacts.data, "--out", folder / "probe")
        still_writing = writer.poll() is None
    finally:
        kill_group(writer)
        writer.wait()
    wrote = (folder / "probe" / "probe.json").is_file()
    effect = ("probe.json written while pretrain --resume held the run" if wrote else "refused, no probe.json") + (
        "" if still_writing else " (the pretrain had ended)")
    return crl.row(4, "probe takes no lock during pretrain --resume", ran, effect, not wrote and still_writing)


def case_5(crl: Crl, artifacts: Artifacts) -> Outcome:
    folder = fresh(crl, "c5")
    data = folder / "data"
    shutil.copytree(artifacts.data, data)
    flip_table_byte(data / "shards" / "shard-00000.h5")
    readers = {"info": ("data", "info", data),
               "view": ("data", "view", data, "--out", folder / "view.png"),
               "pretrain": ("pretrain", data, "--preset", "smoke", "--out", folder / "run", "-q")}
    ran = {name: crl.run(*args) for name, args in readers.items()}
    noticed = {name: r.code != 0 or "damaged" in r.stdout + r.stderr for name, r in ran.items()}
    codes = "/".join(str(r.code) for r in ran.values())
    line = ran["info"].last_line(crl.work)
    passed = [name for name, seen in noticed.items() if not seen]
    effect = f"info/view/pretrain exit {codes}: " + (f"{', '.join(passed)} read it as sound" if passed
                                                      else "every reader refuses it")
    return Outcome(5, "a flipped bit of episodes/reset_seed passes the readers", codes, line, effect, not passed)


def case_6(crl: Crl, artifacts: Artifacts) -> Outcome:
    run = fresh(crl, "c6") / "run"
    shutil.copytree(artifacts.run, run)
    (run / "config.yaml").unlink()
    ran = crl.run("pretrain", artifacts.data, "--out", run, "--resume", "last", "--objective", "rae")
    written = (run / "config.yaml").read_text() if (run / "config.yaml").is_file() else ""
    as_rae = ran.code == 0 and "objective: rae" in written
    effect = ("the crl run continued as rae (config.yaml now says objective: rae)" if as_rae
              else "resume refused, run untouched" if ran.code != 0 and not written else f"exit {ran.code}")
    return crl.row(6, "a run without config.yaml resumes as another objective", ran, effect, ran.code != 0)


def shown(ran: Ran, key: str) -> str:
    """The value ``config show`` prints for the top-level or ``sim.`` key ``key``."""
    indent = "  " if key.startswith("sim.") else ""
    name = key.removeprefix("sim.")
    lines = ran.stdout.splitlines()
    if indent:
        start = next((i for i, line in enumerate(lines) if line.startswith("sim:")), len(lines))
        lines = lines[start + 1:]
    return next((line.split(":", 1)[1].strip() for line in lines if line.startswith(f"{indent}{name}:")), "?")


def case_7(crl: Crl, artifacts: Artifacts) -> Outcome:
    folder = fresh(crl, "c7")
    (folder / "episodes.yaml").write_text("episodes: 2\nepisodes: 5\n")
    (folder / "sim.yaml").write_text("sim:\n  num_uavs: 2\nsim:\n  num_uavs: 3\n")
    keys = crl.run("config", "show", "collect", "--config", folder / "episodes.yaml")
    sections = crl.run("config", "show", "collect", "--config", folder / "sim.yaml")
    read = [f"{what} read as {shown(r, key)}" for what, key, r in
            [("episodes 2 then 5", "episodes", keys), ("sim: twice", "sim.num_uavs", sections)] if r.code == 0]
    effect = "; ".join(read) if read else "both refused, the key named"
    outcome = crl.row(7, "duplicate YAML keys are accepted", keys, effect, not read)
    outcome.exit = f"{keys.code}/{sections.code}"
    return outcome


def case_8(crl: Crl, artifacts: Artifacts) -> Outcome:
    folder = fresh(crl, "c8")
    packed = folder / "packed.h5"
    pack = crl.run("data", "pack", artifacts.data, packed)
    if pack.code != 0:
        return crl.row(8, "data check passes a packed file without content_sha256", pack, "pack failed", False)
    with h5py.File(packed, "r+") as handle:
        had = "content_sha256" in handle.attrs
        if had:
            del handle.attrs["content_sha256"]
    ran = crl.run("data", "check", packed)
    effect = ("check passes it" if ran.code == 0 else "check fails it") + ("" if had else " (pack wrote none)")
    return crl.row(8, "data check passes a packed file without content_sha256", ran, effect, ran.code != 0)


def case_9(crl: Crl, artifacts: Artifacts) -> Outcome:
    cwd = fresh(crl, "c9")
    ran = crl.run("collect", "--out", "", cwd=cwd)
    written = sorted(p.name for p in cwd.iterdir())
    effect = (f"wrote {', '.join(written)} into the current folder" if written else "current folder left empty")
    return crl.row(9, 'collect --out "" writes into the current folder', ran, effect, not written)


def case_10(crl: Crl, artifacts: Artifacts) -> Outcome:
    folder = fresh(crl, "c10")
    log = folder / "reproduce.log"
    parent = crl.start("reproduce", "--jobs", 2, "--out", folder / "study", "--quiet", log=log)
    try:
        started = wait_for(lambda: len(descendants(parent.pid)) >= 2, timeout=180, process=parent)
        if not started:
            return Outcome(10, "kill -9 of reproduce --jobs 2 leaves orphans", str(parent.poll()), last_logged(log),
                           "no stage process started within 180 s, case not run", False)
        time.sleep(2)  # under way, with whatever processes the stage starts
        spawned = descendants(parent.pid)
        effect, held = survivors_after_kill(parent, spawned, folder)
    finally:
        kill_group(parent)
        parent.wait()
    return Outcome(10, "kill -9 of reproduce --jobs 2 leaves orphans", "-9", "(killed)", effect, held)


def case_11(crl: Crl, artifacts: Artifacts) -> Outcome:
    """Rank 1 is found by its environment (LOCAL_RANK 1); rank 0 is killed 5 s after it appears, while under way.
    The run is made long (max_epochs 100000, no step limit) so that the kill lands while it trains."""
    folder = fresh(crl, "c11")
    log = folder / "pretrain.log"
    parent = crl.start("pretrain", artifacts.data, "--preset", "smoke", "--out", folder / "run", "--set", "devices=2",
                       "--set", "strategy=ddp", "--set", "max_epochs=100000", "--set", "max_steps=-1", "-q", log=log)

    def ranks() -> list[int]:
        return [pid for pid in descendants(parent.pid) if environment_value(pid, "LOCAL_RANK") not in ("", "0")]

    try:
        if not wait_for(ranks, timeout=180, process=parent):
            return Outcome(11, "kill -9 of a DDP pretrain leaves rank 1", str(parent.poll()), last_logged(log),
                           "DDP did not start a rank 1 on CPU here within 180 s, case not run", False)
        time.sleep(5)
        effect, held = survivors_after_kill(parent, ranks(), folder, "rank > 0 processes")
    finally:
        kill_group(parent)
        parent.wait()
    return Outcome(11, "kill -9 of a DDP pretrain leaves rank 1", "-9", "(killed)", effect, held)


def alias_bomb(levels: int = 9, fan_out: int = 10) -> str:
    """``sim.arena`` as nested anchors that expand to ``2 * fan_out ** levels`` numbers."""
    items = ["&x0 [1, 1]"] + [f"&x{i} [" + ", ".join([f"*x{i - 1}"] * fan_out) + "]" for i in range(1, levels + 1)]
    return f"sim:\n  arena: [{', '.join(items)}]\n"


def case_12(crl: Crl, artifacts: Artifacts) -> Outcome:
    bomb = fresh(crl, "c12") / "bomb.yaml"
    bomb.write_text(alias_bomb())
    ran = crl.run("config", "show", "collect", "--config", bomb, timeout=BOMB_TIMEOUT_S)
    effect = (f"timed out after {BOMB_TIMEOUT_S} s" if ran.code == "timeout"
              else f"exit {ran.code} after {ran.seconds:.1f} s (interpreter start included)")
    return crl.row(12, "a YAML alias bomb hangs config show", ran, effect, ran.code not in ("timeout", 0))


def case_13(crl: Crl, artifacts: Artifacts) -> Outcome:
    """The episode cell of the first row of a real finetune run's evaluations.csv becomes 'two'."""
    folder = fresh(crl, "c13")
    run = folder / "run"
    shutil.copytree(artifacts.policy_run, run)
    set_first_cell(run / "evaluations.csv", "episode", "two")
    ran = crl.run("evaluate", "--policy", f"a={run}:last", "--episodes", 1, "--out", folder / "eval")
    return crl.row(13, "a non-number in a run's evaluations.csv", ran, ran.said,
                   ran.code != 0 and not ran.traceback_lines)


def set_first_cell(path: Path, column: str, value: str) -> None:
    """``column``'s cell of the first row of the CSV file at ``path`` becomes ``value``."""
    lines = path.read_text().splitlines(keepends=True)
    header = lines[0].rstrip("\n").split(",")
    cells = lines[1].rstrip("\n").split(",")
    cells[header.index(column)] = value
    lines[1] = ",".join(cells) + "\n"
    path.write_text("".join(lines))


def case_14(crl: Crl, artifacts: Artifacts) -> Outcome:
    """Two crl.plugins entry points on the path: a missing module and a module that raises on import."""
    raising = "raise RuntimeError('broken on import')\n"
    env = plugin_env(crl, fresh(crl, "c14") / "site",
                     {"missing": ("no_such_module", None), "raising": ("raising_plugin", raising)})
    ran = crl.run("--help", env=env)
    warnings = [line for line in ran.stderr.splitlines() if line.startswith("warning:")]
    effect = (f"a traceback of {ran.traceback_lines} lines, no help" if ran.traceback_lines
              else f"{len(warnings)} warning lines, help printed" if ran.code == 0 else f"exit {ran.code}")
    outcome = crl.row(14, "a broken plug-in breaks crl --help", ran, effect, ran.code == 0 and not ran.traceback_lines)
    if ran.code == 0 and warnings:
        outcome.line = warnings[-1][:LINE_WIDTH]  # what --help prints last is its box; the warning is the news
    return outcome


def plugin_env(crl: Crl, site: Path, entries: dict[str, tuple[str, str | None]]) -> dict:
    """crl's environment with ``site`` first on its path, holding a ``crl.plugins`` entry point ``NAME = MODULE`` per
    item of ``entries`` (NAME: (MODULE, its source or None for a module that does not exist))."""
    info = site / "probe_crl_plugins-1.0.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: probe-crl-plugins\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text(
        "[crl.plugins]\n" + "".join(f"{name} = {module}\n" for name, (module, _) in entries.items()))
    for module, source in entries.values():
        if source is not None:
            (site / f"{module}.py").write_text(source)
    return {**crl.env, "PYTHONPATH": os.pathsep.join([str(site), crl.env["PYTHONPATH"]])}


@contextlib.contextmanager
def tmpfs(mount: Path, size: str):
    """A tmpfs of ``size`` mounted at ``mount`` (made here) for the block: yields why it could not be (root only),
    or "" when it is."""
    mount.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(mount)], capture_output=True,
                             text=True)
    try:
        yield (mounted.stderr.strip()[:LINE_WIDTH] or "mount failed") if mounted.returncode else ""
    finally:
        if mounted.returncode == 0:
            subprocess.run(["umount", str(mount)], check=False)


def case_15(crl: Crl, artifacts: Artifacts) -> Outcome:
    """A real full disk: the evaluation's folder on a 64 KiB tmpfs (its trials fit, its figures do not)."""
    mount = fresh(crl, "c15") / "disk"
    with tmpfs(mount, "64k") as refused:
        if refused:
            return Outcome(15, "a full disk during evaluate names no path", "-", refused,
                           "could not mount a tmpfs (needs root), case not run", False)
        out = mount / "eval"
        ran = crl.run("evaluate", "--policy", "scripted", "--episodes", 1, "--out", out)
        kept = sorted(p.name for p in out.iterdir()) if out.is_dir() else []
    named = str(out) in ran.stderr
    effect = ("the message names the folder" if named else "no path in the message") + f"; left {', '.join(kept)}"
    return crl.row(15, "a full disk during evaluate names no path", ran, effect, ran.code == 1 and named)


def case_16(crl: Crl, artifacts: Artifacts) -> Outcome:
    out = fresh(crl, "c16") / "eval"
    (out / ".crl-lock").mkdir(parents=True)
    ran = crl.run("evaluate", "--policy", "scripted", "--episodes", 1, "--out", out)
    effect = {1: "exit 1: an OS error", 2: "exit 2: called bad input"}.get(ran.code, f"exit {ran.code}")
    return crl.row(16, "a .crl-lock that is a folder is called bad input", ran, effect, ran.code == 1)


def case_17(crl: Crl, artifacts: Artifacts) -> Outcome:
    show = crl.run("config", "show", "reproduce", "--set", "pretrain.nosuch.deep=1")
    refused = crl.run("reproduce", "--dry-run", "--set", "pretrain.nosuch.deep=1", "--out", fresh(crl, "c17") / "s")
    effect = (f"config show {'accepts' if show.code == 0 else 'refuses'} it, reproduce --dry-run exits "
              f"{refused.code}")
    return crl.row(17, "config show accepts a key reproduce refuses", show, effect, show.code != 0)


# --- issue 35's cases that this tree's round closed ---------------------------------------------------------

def _rewritten_payload(path: Path, change) -> None:
    """``change`` applied to a torch file's payload, saved again with a sidecar that matches (the checksum is valid)."""
    import hashlib

    import torch

    payload = torch.load(path, weights_only=True)
    change(payload)
    torch.save(payload, path)
    Path(f"{path}.sha256").write_text(f"{hashlib.sha256(path.read_bytes()).hexdigest()}  {path.name}\n")


def _flown_as(ran: Ran, work: Path) -> str:
    """What an evaluation that ran reported (its success line), or how it ended."""
    if ran.code != 0:
        return "refused" if not ran.traceback_lines else f"a traceback of {ran.traceback_lines} lines"
    success = [line.strip() for line in ran.stdout.splitlines() if "success" in line]
    return (success[-1] if success else "flown")[:80].replace(str(work), "W")


def _lean_study(crl: Crl, study: Path) -> tuple[tuple, Ran]:
    """A smoke study of one arm, one run and one suite (about 40 s): its command, to run again, and its first run."""
    lean = ("reproduce", "--preset", "smoke", "--objectives", "rae-flown", "--suites", "shapes", "--set",
            "baselines=[]", "--set", "finetune_seeds=[0]", "--set", "anchors=false", "--out", study)
    return lean, crl.run(*lean)


def case_18(crl: Crl, artifacts: Artifacts) -> Outcome:
    folder = fresh(crl, "c18")
    shutil.copytree(artifacts.policy_run, folder / "run")
    policy = folder / "run" / "policy.pt"
    _rewritten_payload(policy, lambda p: p["actor"].__setitem__(
        next(iter(p["actor"])), p["actor"][next(iter(p["actor"]))] * float("nan")))
    ran = crl.run("evaluate", "--policy", f"nan={policy}", "--episodes", 1, "--out", folder / "eval")
    return crl.row(18, "a policy with NaN weights (valid sidecar) is flown", ran, _flown_as(ran, crl.work),
                   ran.code == 2)


def case_19(crl: Crl, artifacts: Artifacts) -> Outcome:
    """Two validations of two episodes (after episode 4: 0.5, 0.5; after 20: 1.0, 0.5, the best); one flipped bit
    moves the later one's first row (episode 20 -> 4) into the earlier, which `RUN:best` then selects (0.67 > 0.5)."""
    folder = fresh(crl, "c19")
    run = folder / "run"
    shutil.copytree(artifacts.policy_run, run)
    policies = run / "policies"
    kept = sorted(policies.glob("episode-*.pt"))[-1]
    for episode in (4, 20):
        for suffix in ("", ".sha256"):
            target = policies / f"episode-{episode:05d}.pt{suffix}"
            shutil.copy(f"{kept}{suffix}", target)
            if suffix:
                target.write_text(target.read_text().replace(kept.name, f"episode-{episode:05d}.pt"))
    (run / "evaluations.csv").write_text(
        "uav_steps,episode,validation_episode,success_rate,collision_rate,timeout_rate,return\n"
        "10,4,0,0.5,0.5,0.0,1\n10,4,1,0.5,0.5,0.0,1\n20,4,0,1.0,0.0,0.0,1\n20,20,1,0.5,0.5,0.0,1\n")
    ran = crl.run("evaluate", "--policy", f"a={run}:best", "--episodes", 1, "--out", folder / "eval")
    flown = ""
    if ran.code == 0:
        trials = (folder / "eval" / "trials.csv").read_text()
        flown = "flew episode-00004.pt" if "episode-00004.pt" in trials else "flew episode-00020.pt"
    return crl.row(19, "a flipped episode number in evaluations.csv", ran, flown or _flown_as(ran, crl.work),
                   ran.code == 2)


def case_20(crl: Crl, artifacts: Artifacts) -> Outcome:
    import re

    study = fresh(crl, "c20") / "study"
    lean, first = _lean_study(crl, study)
    if first.code != 0:
        return crl.row(20, "one edited number in metrics.json reaches the report", first, "the study did not run",
                       False)
    metrics = study / "eval" / "shapes" / "metrics.json"
    metrics.write_text(re.sub(r'"mean": [0-9.]+', '"mean": 1.0', metrics.read_text(), count=1))
    again = crl.run(*lean)
    redone = " ran 1 stage" in again.stdout  # the evaluation, whose metrics.json no longer matches its sidecar
    effect = "the evaluation ran again" if redone else "every stage skipped, the edited number reported"
    return crl.row(20, "one edited number in metrics.json reaches the report", again, effect,
                   again.code == 0 and redone)


def case_21(crl: Crl, artifacts: Artifacts) -> Outcome:
    """A SAC zip whose policy_class entry is a pickled os.system call."""
    script = """
import base64, json, os, sys, zipfile
import gymnasium
import crl.sim  # registers crl's envs
from stable_baselines3 import SAC
env = gymnasium.make("crl/SingleUAV-v0", num_uavs=2, image_size=32, num_obstacles=2, max_steps=12)
SAC("MultiInputPolicy", env, buffer_size=10, policy_kwargs={"net_arch": [8]}).save(sys.argv[1])
class Evil:
    def __reduce__(self):
        return os.system, ("touch " + sys.argv[2],)
import cloudpickle
with zipfile.ZipFile(sys.argv[1]) as archive:
    files = {name: archive.read(name) for name in archive.namelist()}
data = json.loads(files["data"])
data["policy_class"] = {":type:": "<class 'abc.ABCMeta'>", \
":serialized:": base64.b64encode(cloudpickle.dumps(Evil())).decode()}
files["data"] = json.dumps(data).encode()
with zipfile.ZipFile(sys.argv[1], "w") as archive:
    for name, content in files.items():
        archive.writestr(name, content)
"""
    folder = fresh(crl, "c21")
    marker = folder / "code-ran"
    made = subprocess.run([sys.executable, "-c", script, str(folder / "evil.zip"), str(marker)],
                          env=crl.env, cwd=folder, capture_output=True, text=True)
    if made.returncode != 0:
        return Outcome(21, "sb3:evil.zip runs a pickled os.system", "-", made.stderr.strip()[-LINE_WIDTH:],
                       "the zip could not be made", False)
    ran = crl.run("evaluate", "--policy", f"sb3:{folder / 'evil.zip'}", "--episodes", 1, "--out", folder / "eval")
    ran_code = marker.exists()
    return crl.row(21, "sb3:evil.zip runs a pickled os.system", ran,
                   "the pickled command ran" if ran_code else "nothing ran", not ran_code and ran.code == 2)


def case_22(crl: Crl, artifacts: Artifacts) -> Outcome:
    folder = fresh(crl, "c22")
    os.mkfifo(folder / "settings.yaml")
    ran = crl.run("collect", "--config", folder / "settings.yaml", "--out", folder / "out", timeout=30)
    misleading = "does not exist" in ran.stderr
    return crl.row(22, "--config given a FIFO", ran,
                   "says the file does not exist" if misleading else "says what it is",
                   ran.code == 2 and not misleading)


def case_23(crl: Crl, artifacts: Artifacts) -> Outcome:
    folder = fresh(crl, "c23")
    data, run = folder / "data", folder / "run"
    shutil.copytree(artifacts.data, data)
    crl.run("pretrain", data, "--preset", "smoke", "--out", run, "--max-steps", 1, "-q")
    crl.run("collect", "--preset", "smoke", "--out", data, "--seed", 5, "--overwrite", "-q")
    before = (run / "data_fingerprint.txt").read_text() if (run / "data_fingerprint.txt").is_file() else ""
    ran = crl.run("pretrain", data, "--preset", "smoke", "--out", run, "--max-steps", 2, "--resume", "last", "-q")
    after = (run / "data_fingerprint.txt").read_text() if (run / "data_fingerprint.txt").is_file() else ""
    effect = "trained on the other data, fingerprint rewritten" if ran.code == 0 and before != after else (
        "refused, run unchanged" if before == after else "fingerprint rewritten")
    return crl.row(23, "pretrain --resume on a dataset collected again at its path", ran, effect, ran.code == 2)


def case_24(crl: Crl, artifacts: Artifacts) -> Outcome:
    study = fresh(crl, "c24") / "study"
    lean, first = _lean_study(crl, study)
    marker = study / "stages" / "collect.json"
    if first.code != 0 or not marker.is_file():
        return crl.row(24, "a truncated stage marker on a reproduce rerun", first, "the study did not run", False)
    marker.write_text(marker.read_text()[:40])
    again = crl.run(*lean)
    return crl.row(24, "a truncated stage marker on a reproduce rerun", again, again.said,
                   again.code == 2 and not again.traceback_lines)


def case_25(crl: Crl, artifacts: Artifacts) -> Outcome:
    folder = fresh(crl, "c25")
    shutil.copytree(artifacts.policy_run, folder / "run")
    policy = folder / "run" / "policy.pt"
    _rewritten_payload(policy, lambda p: p["actor"].pop(next(iter(p["actor"]))))
    ran = crl.run("evaluate", "--policy", f"x={policy}", "--episodes", 1, "--out", folder / "eval")
    return crl.row(25, "a policy missing a tensor (valid sidecar)", ran, ran.said,
                   ran.code == 2 and not ran.traceback_lines)


def _other_encoder(crl: Crl, artifacts: Artifacts, folder: Path) -> Path:
    """A second valid encoder of the same shape (another pretrain seed), its sidecar beside it."""
    crl.run("pretrain", artifacts.data, "--preset", "smoke", "--out", folder / "other", "--seed", 3, "--max-steps", 1,
            "-q")
    return folder / "other" / "encoder.pt"


def _replace_with(source: Path, target: Path) -> None:
    for suffix in ("", ".sha256"):
        shutil.copy(f"{source}{suffix}", f"{target}{suffix}")


def case_26(crl: Crl, artifacts: Artifacts) -> Outcome:
    folder = fresh(crl, "c26")
    study = folder / "study"
    lean, first = _lean_study(crl, study)
    if first.code != 0:
        return crl.row(26, "a finished study's encoder replaced: its finetune is skipped", first,
                       "the study did not run", False)
    _replace_with(_other_encoder(crl, artifacts, folder), study / "pretrain" / "rae-flown-p0" / "encoder.pt")
    again = crl.run(*lean)
    skipped = " ran 0 stage(s)" in again.stdout
    effect = ("every stage skipped: the policy trained on the old encoder reported" if skipped else
              "the finetune and the evaluation ran again, the old run set aside"
              if (study / "finetune" / "rae-flown-frozen-p0-f0.superseded-1").is_dir() else "ran again")
    return crl.row(26, "a finished study's encoder replaced: its finetune is skipped", again, effect,
                   again.code == 0 and not skipped)


def case_27(crl: Crl, artifacts: Artifacts) -> Outcome:
    folder = fresh(crl, "c27")
    data, other = folder / "data", folder / "other"
    shutil.copytree(artifacts.data, data)
    crl.run("collect", "--preset", "smoke", "--out", other, "--seed", 5, "-q")
    target = data / "shards" / "shard-00000.h5"
    shutil.copy(other / "shards" / "shard-00000.h5", target)
    manifest = json.loads((data / "manifest.json").read_text())
    manifest["shards"][0].update(sha256=sha256_file(target), bytes=target.stat().st_size)
    (data / "manifest.json").write_text(json.dumps(manifest))
    ran = crl.run("pretrain", data, "--preset", "smoke", "--out", folder / "run", "--max-steps", 1, "-q")
    effect = "trained on it" if ran.code == 0 else "refused, nothing trained"
    return crl.row(27, "a swapped shard listed with its own sha256 is read by pretrain", ran, effect, ran.code == 2)


def sha256_file(path: Path) -> str:
    import hashlib

    return hashlib.sha256(path.read_bytes()).hexdigest()


def case_28(crl: Crl, artifacts: Artifacts) -> Outcome:
    folder = fresh(crl, "c28")
    encoder = folder / "pre" / "encoder.pt"
    encoder.parent.mkdir()
    _replace_with(artifacts.run / "encoder.pt", encoder)
    common = ("finetune", "--preset", "smoke", "--encoder", encoder, "--out", folder / "run", "-q", "--no-progress")
    crl.run(*common, "--episodes", 1)
    _replace_with(_other_encoder(crl, artifacts, folder), encoder)  # trained again at the same path
    ran = crl.run(*common, "--episodes", 2, "--resume")
    effect = "resumed on the other encoder" if ran.code == 0 else "refused, run unchanged"
    return crl.row(28, "finetune --resume after its encoder's file changed", ran, effect, ran.code == 2)


# --- issue 35's cases that the next round closed ------------------------------------------------------------

def case_29(crl: Crl, artifacts: Artifacts) -> Outcome:
    """An evaluation's marker edited to list lnk/victim.txt, where lnk is a link in the folder to a folder outside."""
    name = "a marker listing a name through a link in its folder"
    folder = fresh(crl, "c29")
    out, outside = folder / "eval", folder / "outside"
    evaluate = ("evaluate", "--policy", "scripted", "--episodes", 1, "--seeds", 1, "--out", out)
    first = crl.run(*evaluate, "-q")
    if first.code != 0:
        return crl.row(29, name, first, "the first evaluation failed, case not run", False)
    outside.mkdir()
    (outside / "victim.txt").write_text("mine")
    (out / "lnk").symlink_to(outside)
    marker = json.loads((out / ".crl-outputs.json").read_text())
    (out / ".crl-outputs.json").write_text(json.dumps({**marker, "files": [*marker["files"], "lnk/victim.txt"]}))
    ran = crl.run(*evaluate)
    kept = (outside / "victim.txt").is_file()
    return crl.row(29, name, ran, "outside/victim.txt kept" if kept else "outside/victim.txt deleted", kept)


def _dataset_copy(crl: Crl, artifacts: Artifacts, name: str) -> Path:
    data = fresh(crl, name) / "data"
    shutil.copytree(artifacts.data, data)
    return data


def case_30(crl: Crl, artifacts: Artifacts) -> Outcome:
    data = _dataset_copy(crl, artifacts, "c30")
    notes = data.parent / "notes.txt"
    notes.write_text("my notes\n")
    (data / ".crl-lock").unlink(missing_ok=True)
    os.link(notes, data / ".crl-lock")
    ran = crl.run("collect", "--preset", "smoke", "--out", data)
    kept = notes.read_text() == "my notes\n"
    effect = "notes.txt kept" if kept else f"notes.txt now reads {notes.read_text().strip()[:60]!r}"
    return crl.row(30, "collect writes its pid into a user's file hard-linked as .crl-lock", ran, effect,
                   kept and ran.code == 2)


def case_31(crl: Crl, artifacts: Artifacts) -> Outcome:
    data = _dataset_copy(crl, artifacts, "c31")
    with (data / "README.md").open("ab") as card:
        card.write(b"\xff\xfe bad \x80\n")
    ran = crl.run("data", "card", data)
    return crl.row(31, "data card on a README that is not UTF-8", ran, ran.said,
                   ran.code == 2 and not ran.traceback_lines)


def case_32(crl: Crl, artifacts: Artifacts) -> Outcome:
    run = fresh(crl, "c32") / "run"
    shutil.copytree(artifacts.policy_run, run)
    set_first_cell(run / "metrics.csv", "episode", "x5")
    ran = crl.run("finetune", "--preset", "smoke", "--encoder", artifacts.run / "encoder.pt", "--out", run, "--resume",
                  "--episodes", 4, "-q", "--no-progress")
    return crl.row(32, "finetune --resume on an x5 in metrics.csv", ran, ran.said,
                   ran.code == 2 and not ran.traceback_lines)


def case_33(crl: Crl, artifacts: Artifacts) -> Outcome:
    env = plugin_env(crl, fresh(crl, "c33") / "site", {"ki": ("plug_ki", "raise KeyboardInterrupt\n")})
    ran = crl.run("config", "show", "collect", env=env)
    return crl.row(33, "a plug-in raising KeyboardInterrupt at import", ran, ran.said,
                   ran.code == 130 and not ran.traceback_lines)


def case_34(crl: Crl, artifacts: Artifacts) -> Outcome:
    env = plugin_env(crl, fresh(crl, "c34") / "site", {"exit3": ("plug_exit3", "import sys\nsys.exit(3)\n")})
    ran = crl.run("config", "show", "collect", env=env)
    warned = [line for line in ran.stderr.splitlines() if line.startswith("warning: plug-in 'exit3'")]
    effect = "warned, the command ran" if ran.code == 0 and warned else f"exit {ran.code}, {ran.said}"
    outcome = crl.row(34, "a plug-in calling sys.exit(3) at import", ran, effect, ran.code == 0 and bool(warned))
    if warned:
        outcome.line = warned[0][:LINE_WIDTH]  # the command's own last line is its YAML; the warning is the news
    return outcome


def case_35(crl: Crl, artifacts: Artifacts) -> Outcome:
    folder = fresh(crl, "c35")
    env = plugin_env(crl, folder / "site", {"printer": ("plug_printer", "print('hello from plugin')\n")})
    shown = crl.run("config", "show", "collect", env=env)
    (folder / "shown.yaml").write_text(shown.stdout)
    again = crl.run("config", "show", "collect", "--config", folder / "shown.yaml", env=env)
    polluted = "hello from plugin" in shown.stdout
    effect = ("the print went to stdout" if polluted else "the print went to stderr") + (
        f"; config show > FILE then --config FILE: exit {again.code}")
    return crl.row(35, "a plug-in printing at import", again, effect, not polluted and again.code == 0)


def case_36(crl: Crl, artifacts: Artifacts) -> Outcome:
    """A real full disk: the finetune run's folder on a 256 KiB tmpfs (its logs fit, its checkpoint does not)."""
    name = "finetune on a full disk"
    mount = fresh(crl, "c36") / "disk"
    with tmpfs(mount, "256k") as refused:
        if refused:
            return Outcome(36, name, "-", refused, "could not mount a tmpfs (needs root), case not run", False)
        ran = crl.run("finetune", "--preset", "smoke", "--encoder", artifacts.run / "encoder.pt", "--out",
                      mount / "run", "--no-progress")
    named = "no space left writing" in ran.stderr and str(mount / "run") in ran.stderr
    effect = ran.said + ("; the message names the folder" if named else "")
    return crl.row(36, name, ran, effect, ran.code == 1 and named and not ran.traceback_lines)


def case_37(crl: Crl, artifacts: Artifacts) -> Outcome:
    dotted = fresh(crl, "c37") / "dotted.yaml"
    dotted.write_text("sim.num_uavs: 2\n")
    ran = crl.run("config", "show", "collect", "--config", dotted)
    value = shown(ran, "sim.num_uavs") if ran.code == 0 else ""
    return crl.row(37, "a dotted key (sim.num_uavs: 2) in a --config file", ran,
                   f"read as sim.num_uavs {value}" if value else "refused", value == "2")


def case_38(crl: Crl, artifacts: Artifacts) -> Outcome:
    """An immutable .crl-lock (chattr +i: root ignores a mode of 444) in a dataset folder, then data card."""
    name = "a .crl-lock that can't be written is blamed on its folder"
    data = _dataset_copy(crl, artifacts, "c38")
    lock = data / ".crl-lock"
    lock.touch()
    made = subprocess.run(["chattr", "+i", str(lock)], capture_output=True, text=True)
    if made.returncode != 0:
        return Outcome(38, name, "-", made.stderr.strip()[:LINE_WIDTH], "chattr +i is not possible here, case not run",
                       False)
    try:
        ran = crl.run("data", "card", data)
    finally:
        subprocess.run(["chattr", "-i", str(lock)], check=False)
    named = "lock file" in ran.stderr
    return crl.row(38, name, ran, "the message names the lock file" if named else "the message blames the folder",
                   ran.code == 1 and named)


def case_39(crl: Crl, artifacts: Artifacts) -> Outcome:
    data = _dataset_copy(crl, artifacts, "c39")
    card = data / "README.md"
    card.write_text(card.read_text().replace("license: unknown", "license: [unclosed", 1))
    ran = crl.run("data", "card", data, "--license", "cc-by-4.0", "--author", "me", "--author-email", "me@x.org")
    replaced = ran.code == 0 and "license: cc-by-4.0" in card.read_text()
    return crl.row(39, "invalid README front matter, then the three flags its error advises", ran,
                   "the card was replaced" if replaced else "the same error again", replaced)


CASES = [case_1, case_2, case_3, case_4, case_5, case_6, case_7, case_8, case_9, case_10, case_11, case_12, case_13,
         case_14, case_15, case_16, case_17, case_18, case_19, case_20, case_21, case_22, case_23, case_24, case_25,
         case_26, case_27, case_28, case_29, case_30, case_31, case_32, case_33, case_34, case_35, case_36, case_37,
         case_38, case_39]
NEEDS_ARTIFACTS = {3, 4, 5, 6, 8, 11, 13, 18, 19, 23, 25, 26, 27, 28, 30, 31, 32, 36, 38, 39}


# --- output ---------------------------------------------------------------------------------------------------

def verdict(outcome: Outcome) -> str:
    return "held" if outcome.held else "failed"


def print_row(outcome: Outcome) -> None:
    print(f"{outcome.number:>2}. {outcome.name}\n    exit {outcome.exit} | {outcome.line}\n"
          f"    {outcome.effect} | {verdict(outcome)} ({outcome.seconds:.0f} s)", flush=True)


def markdown_table(before: dict, after: dict) -> str:
    """Both runs' rows side by side, as docs/reliability.md shows them."""
    def cell(row: dict) -> str:
        return f"{row['exit']} · `{row['line'].replace('|', '/').replace('`', '')}` · {row['effect']} · " \
               f"**{'held' if row['held'] else 'failed'}**"

    lines = ["| case | before: exit · last line · effect | after: exit · last line · effect |", "|---|---|---|"]
    for old, new in zip(before["cases"], after["cases"]):
        lines.append(f"| {old['number']}. {old['name']} | {cell(old)} | {cell(new)} |")
    return "\n".join(lines)


def probe(src: Path, work: Path, only: set[int]) -> dict:
    crl = Crl(src, work)
    commit = subprocess.run(["git", "-C", str(src), "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip()
    print(f"crl at {src} (commit {commit or '?'}), work folder {work}", flush=True)
    start = time.monotonic()
    artifacts = make_artifacts(crl) if only & NEEDS_ARTIFACTS else None
    outcomes = []
    for case in CASES:
        number = int(case.__name__.split("_")[1])
        if number not in only:
            continue
        if number in NEEDS_ARTIFACTS and artifacts.problems:
            outcome = Outcome(number, case.__name__, "-", artifacts.problems[0][:LINE_WIDTH],
                              "the smoke artifacts could not be made, case not run", False)
        else:
            started = time.monotonic()
            outcome = case(crl, artifacts)
            outcome.seconds = round(time.monotonic() - started, 1)
        outcomes.append(outcome)
        print_row(outcome)
    seconds = time.monotonic() - start
    held = sum(o.held for o in outcomes)
    print(f"{held} of {len(outcomes)} cases held, {len(outcomes) - held} failed, in {seconds:.0f} s", flush=True)
    return {"src": str(src), "commit": commit, "seconds": round(seconds), "cases": [asdict(o) for o in outcomes]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--src", type=Path, help="crl source tree (its src/ goes on PYTHONPATH)")
    parser.add_argument("--cases", default="", help="comma list of case numbers (default: all)")
    parser.add_argument("--json", type=Path, help="also write the rows to this JSON file")
    parser.add_argument("--keep", action="store_true", help="keep the work folder")
    parser.add_argument("--table", nargs=2, type=Path, metavar=("BEFORE", "AFTER"),
                        help="print the Markdown table of two --json files and exit")
    args = parser.parse_args()
    if args.table:
        before, after = (json.loads(path.read_text()) for path in args.table)
        print(markdown_table(before, after))
        return
    if args.src is None:
        parser.error("--src is required (or --table BEFORE AFTER)")
    only = {int(n) for n in args.cases.split(",") if n.strip()} or set(range(1, len(CASES) + 1))
    work = Path(tempfile.mkdtemp(prefix="probe_faults-"))
    try:
        result = probe(args.src.resolve(), work, only)
    finally:
        if args.keep:
            print(f"kept {work}")
        else:
            shutil.rmtree(work, ignore_errors=True)
    if args.json:
        args.json.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
