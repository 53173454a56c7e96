"""``trials.csv``: one row per UAV trial, written with checkpoint paths relative to the evaluation folder and
read back with its fields typed.

It is kept with a sha256 sidecar (``crl.checksums``, as encoders and policies are) that every read verifies: a
flipped byte that keeps the CSV well-formed (a header letter, a digit, a line break) would otherwise be read as
other trials. A trials.csv from a crl before the sidecar is read unverified.
"""

from __future__ import annotations

import csv
import os
from pathlib import Path

from crl.checksums import sidecar, verify_checksum
from crl.errors import UserError, csv_number
from crl.files import atomic_path
from crl.integrations import sb3_source
from crl.policy_source import BUILT_IN
from crl.run_files import TRIALS_CSV
from crl.run_identity import RUN_COLUMNS, Run

TRIAL_FIELDS = ("suite", "scenario", "seen", "policy", "checkpoint", "checkpoint_index", "eval_seed", "episode",
                "reset_seed", "agent", "outcome", "success", "crashed", "path_length", "flight_time",
                "start_goal_distance", "num_uavs", "num_obstacles", "shape", "weather", "world", "world_id", "transfer",
                *RUN_COLUMNS)
"""``checkpoint`` is relative to the evaluation folder (a moved study folder keeps its report); ``world`` and
``world_id`` name the world flown (``crl.config.worlds``), ``transfer`` marks a policy flown outside the world it
was trained in; the last columns are the run that flew it (``crl.run_identity``): ``algorithm`` is the protocol
that trained a crl policy (``sac``, ``dagger``; empty for built-in and SB3 policies)."""

DAMAGED_HINT = "evaluate again into a new --out"


TRIALS_FILES = (TRIALS_CSV, sidecar(TRIALS_CSV).name)
"""What an evaluation folder holds of its trials (its output marker lists both)."""


def write_trials(trials: list[dict], path: Path, folder: Path | None = None) -> Path:
    """``trials`` as CSV; with ``folder``, checkpoint paths relative to it (built-in policy names stay as they are)."""
    def relative(source: str) -> str:
        if folder is None or source in BUILT_IN or sb3_source(source):
            return source
        return os.path.relpath(Path(source).resolve(), Path(folder).resolve())

    with atomic_path(path, checksum=True) as temporary, temporary.open("w", newline="") as f:
        writer = csv.DictWriter(f, TRIAL_FIELDS)
        writer.writeheader()
        writer.writerows({**t, "checkpoint": relative(t["checkpoint"])} for t in trials)
    return path


def read_trials(path: str | Path) -> list[dict]:
    """Trial records back from ``trials.csv`` with their numeric and boolean fields typed; a damaged file or cell
    is one line naming the file (and row)."""
    floats = ("path_length", "flight_time", "start_goal_distance")
    ints = ("checkpoint_index", "eval_seed", "episode", "reset_seed", "agent", "num_uavs", "num_obstacles")
    verify_checksum(path, "trials file", DAMAGED_HINT)
    rows = []
    try:
        with Path(path).open(newline="") as f:
            reader = csv.DictReader(f)
            for number, row in enumerate(reader, start=1):
                for kinds, kind in ((floats, float), (ints, int)):
                    for k in kinds:
                        row[k] = csv_number(row, k, kind, str(path), number, reader.line_num)
                for k in ("success", "crashed", "transfer"):
                    row[k] = row.get(k) == "True"  # trials.csv from before worlds has no transfer column
                row["seen"] = {"True": True, "False": False}.get(row.get("seen"))
                if not isinstance(row.get("policy"), str) or not isinstance(row.get("scenario"), str):
                    raise UserError(f"{str(path)}: row {number} (line {reader.line_num}) has no policy or scenario; "
                                    "fix or delete that row")
                rows.append({**row, **_run_of_row(row, str(path), number).columns()})
    except (UnicodeDecodeError, csv.Error) as error:
        raise UserError(f"{str(path)} is not a readable trials.csv ({error}); {DAMAGED_HINT}") from None
    return rows


def _run_of_row(row: dict, path: str, number: int) -> Run:
    """The row's run from its identity columns; in a trials.csv from before them, derived here, once, from what
    it has: a built-in or SB3 policy is a run of its own, a crl policy's run folder was named ``Run.name``."""
    if row.get("arm"):
        try:
            return Run.of(row)
        except ValueError:
            raise UserError(f"{path}: row {number} has pretrain_seed {row.get('pretrain_seed')!r} and finetune_seed "
                            f"{row.get('finetune_seed')!r}, not seeds; {DAMAGED_HINT}") from None
    checkpoint = str(row.get("checkpoint", ""))
    if checkpoint in BUILT_IN or sb3_source(checkpoint):
        return Run(row["policy"], None, 0, algorithm=row.get("algorithm") or "")
    folder = Path(checkpoint).parent
    name = (folder.parent if folder.name == "policies" else folder).name
    head, _, finetune = name.rpartition("-f")
    if not head or not finetune.isdigit():
        return Run(row["policy"], None, int(row.get("checkpoint_index") or 0), algorithm=row.get("algorithm") or "")
    arm, _, pretrain = head.rpartition("-p")
    if not (arm and pretrain.isdigit()):
        arm, pretrain = head, ""
    return Run(arm, int(pretrain) if pretrain else None, int(finetune), algorithm=row.get("algorithm") or "sac")
