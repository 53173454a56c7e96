"""Are two study folders the same results? The check that a change which should move nothing moved nothing.

Given two folders written by ``crl reproduce`` (or any crl command), every file in either is compared by what it
holds, with each folder's own path written as ``<out>`` so that two run folders compare:
- CSV (trials.csv, metrics.csv, evaluations.csv): header and every cell;
- JSON (study.json, metrics.json, manifests, stage markers) and YAML (config files): key by key;
- torch files (encoder.pt, policy.pt, checkpoints): loaded weights-only, every tensor with ``torch.equal``;
- HDF5 (shards, packed files): every dataset array and every attribute; ``.npz`` archives: every array;
- anything else but the kinds in ``SKIPPED``: byte for byte.
Only the entries in ``IGNORED_KEYS`` (timings, and a checksum of a file that holds paths) are left out,
wherever they appear (a CSV column, a JSON, YAML or torch dict key, an HDF5 attribute). One line per file
(identical, differs with what, only in one folder, skipped with why, present in both or not), then a summary;
the exit status is 1 when a compared file differs or is in one folder only.

    python benchmarks/compare_runs.py BEFORE AFTER [--quiet]
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import re
import sys
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import torch
import yaml

IGNORED_KEYS = frozenset({
    "seconds",          # stage markers, metrics.csv, evaluations.csv, the finetune RunState: wall time
    "finished_at",      # stage markers: when a stage ended
    "summary",          # stage markers: the stage's one-line summary, with its wall time and rate
    "created",          # dataset manifest: when the collection started
    "uav_steps_per_s",  # metrics.csv: UAV-steps per wall second
    "updates_per_s",    # metrics.csv: SAC updates per wall second
    "encoder_sha256",   # finetune checkpoints: the encoder file's bytes hold its run paths and torch's per-save
                        # serialization id (the encoder itself is compared tensor by tensor)
})
"""Timing fields, and one checksum of paths: the only entries two runs of the same settings may differ in."""

SKIPPED = {
    ".sha256": "a checksum sidecar: the file it checks is compared itself (and holds paths and times)",
    ".png": "a picture drawn from the numbers compared here",
    ".md": "prose over the numbers compared here, with wall times",
    ".crl-lock": "a lock file",
}
"""Kinds of file not compared, by how the name ends, with why."""

EVENTS = "events.out.tfevents"
"""TensorBoard event files hold wall times in every record; their numbers are metrics.csv's, compared."""


def normalised(text: str, folder: Path) -> str:
    """``text`` with the folder's path (absolute, resolved, and as given where that has a ``/``) written as ``<out>``
    where it stands as a whole path: a folder given as ``main`` leaves "the main effect", ``crl-frozen-main-f0`` and
    ``../main`` as they are."""
    given = [str(folder)] if "/" in str(folder) else []
    for spelling in sorted({*given, str(folder.absolute()), str(folder.resolve())}, key=len, reverse=True):
        text = re.sub(rf"(?<![\w./-]){re.escape(spelling)}(?![\w.-])", "<out>", text)
    return text


def cleaned(value: Any, folder: Path) -> Any:
    """``value`` without ``IGNORED_KEYS`` at any depth and with the folder's path normalised in every string."""
    if isinstance(value, dict):
        return {key: cleaned(item, folder) for key, item in value.items() if key not in IGNORED_KEYS}
    if isinstance(value, (list, tuple)):
        return [cleaned(item, folder) for item in value]
    if isinstance(value, str):
        return normalised(value, folder)
    if isinstance(value, bytes):
        return normalised(value.decode("utf-8", "backslashreplace"), folder)
    if isinstance(value, np.ndarray) and value.dtype.kind in "OSU":
        return [cleaned(item, folder) for item in value.tolist()]
    return value


def value_differences(one: Any, other: Any, where: str = "") -> list[str]:
    """Where two cleaned values differ, one line each: dicts key by key, lists item by item, tensors and arrays
    with their dtype, shape and values (NaN equal to NaN), anything else with ``==``."""
    here = where or "the contents"
    if isinstance(one, dict) and isinstance(other, dict):
        found = [f"{where}.{key}: only in the first" for key in one if key not in other]
        found += [f"{where}.{key}: only in the second" for key in other if key not in one]
        for key in one:
            if key in other:
                found += value_differences(one[key], other[key], f"{where}.{key}" if where else str(key))
        return found
    if isinstance(one, list) and isinstance(other, list):
        if len(one) != len(other):
            return [f"{here}: {len(one)} items against {len(other)}"]
        return [line for index, (a, b) in enumerate(zip(one, other))
                for line in value_differences(a, b, f"{where}[{index}]")]
    if isinstance(one, torch.Tensor) and isinstance(other, torch.Tensor):
        if one.dtype != other.dtype or one.shape != other.shape:
            return [f"{here}: {one.dtype} {tuple(one.shape)} against {other.dtype} {tuple(other.shape)}"]
        if torch.equal(one, other) or (one.is_floating_point() and torch.equal(one.isnan(), other.isnan())
                                       and torch.equal(one.nan_to_num(), other.nan_to_num())):
            return []
        return [f"{here}: tensor values differ{largest_gap(one.double().numpy(), other.double().numpy())}"]
    if isinstance(one, np.ndarray) and isinstance(other, np.ndarray):
        if one.dtype != other.dtype or one.shape != other.shape:
            return [f"{here}: {one.dtype} {one.shape} against {other.dtype} {other.shape}"]
        if np.array_equal(one, other, equal_nan=one.dtype.kind in "fc"):
            return []
        return [f"{here}: array values differ{largest_gap(one, other)}"]
    if type(one) is not type(other) and not (isinstance(one, (int, float)) and isinstance(other, (int, float))):
        return [f"{here}: {type(one).__name__} against {type(other).__name__}"]
    if one == other or (isinstance(one, float) and math.isnan(one) and math.isnan(other)):
        return []
    return [f"{here}: {short(one)} != {short(other)}"]


def largest_gap(one: np.ndarray, other: np.ndarray) -> str:
    """`` (N of M entries, largest |difference| X)`` for numeric arrays; empty for others."""
    if one.dtype.kind not in "biufc":
        return ""
    gap = np.abs(one.astype(np.float64) - other.astype(np.float64))
    return f" ({int((gap > 0).sum())} of {gap.size} entries, largest |difference| {np.nanmax(gap):.3g})"


def short(value: Any) -> str:
    """``repr`` of a value, cut to 60 characters for a report line."""
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def csv_rows(path: Path) -> dict[str, Any]:
    """A CSV file as its header and rows, without the ignored columns."""
    with path.open(newline="") as handle:
        reader = csv.DictReader(handle)
        header = [name for name in reader.fieldnames or [] if name not in IGNORED_KEYS]
        return {"header": header, "rows": list(reader)}


def hdf5_contents(path: Path) -> dict[str, Any]:
    """Every dataset array and attribute of an HDF5 file, by its path inside the file."""
    contents: dict[str, Any] = {}
    with h5py.File(path, "r") as handle:
        def visit(name: str, item: Any) -> None:
            if isinstance(item, h5py.Dataset):
                contents[f"/{name}"] = item[()]
            contents[f"/{name}@attrs"] = {key: attribute(item.attrs[key]) for key in sorted(item.attrs)}
        contents["/@attrs"] = {key: attribute(handle.attrs[key]) for key in sorted(handle.attrs)}
        handle.visititems(visit)
    return contents


def attribute(value: Any) -> Any:
    """An HDF5 attribute as a value to compare: a JSON string read as JSON (so that its ignored keys go)."""
    if isinstance(value, bytes):
        value = value.decode("utf-8", "backslashreplace")
    if isinstance(value, str) and value[:1] in "{[":
        try:
            return json.loads(value)
        except ValueError:
            return value
    return value


def contents(path: Path) -> Any:
    """What a file holds, read by its kind (``None``: compare its bytes)."""
    name = path.name
    if name.endswith(".csv"):
        return csv_rows(path)
    if name.endswith(".json"):
        return json.loads(path.read_text())
    if name.endswith((".yaml", ".yml")):
        return yaml.safe_load(path.read_text())
    if name.endswith((".pt", ".ckpt")):
        return torch.load(path, map_location="cpu", weights_only=True)
    if name.endswith((".h5", ".hdf5")):
        return hdf5_contents(path)
    if name.endswith(".npz"):  # a zip archive: its members' times differ between runs, their arrays should not
        with np.load(path, allow_pickle=False) as archive:
            return {key: archive[key] for key in archive.files}
    return None


def skipped_because(relative: str) -> str | None:
    """Why a file is not compared, or None."""
    name = relative.rsplit("/", 1)[-1]
    if name.startswith(EVENTS):
        return "a TensorBoard event file (wall times in every record; its numbers are metrics.csv's)"
    return next((why for ending, why in SKIPPED.items() if name.endswith(ending)), None)


def compare_file(relative: str, first: Path, second: Path) -> tuple[str, str]:
    """(verdict, detail) for one file present in both folders."""
    one_path, other_path = first / relative, second / relative
    try:
        one, other = contents(one_path), contents(other_path)
        note = ""
    except Exception as error:  # a file its kind's reader refuses (not weights-only, say): its bytes
        one = other = None
        note = f" (read as bytes: {type(error).__name__})"
    if one is None or other is None:
        a = normalised(one_path.read_bytes().decode("utf-8", "surrogateescape"), first)
        b = normalised(other_path.read_bytes().decode("utf-8", "surrogateescape"), second)
        return ("identical", note.strip(" ()")) if a == b else ("differs", "bytes differ" + note)
    found = value_differences(cleaned(one, first), cleaned(other, second))
    if not found:
        return "identical", ""
    more = f" (and {len(found) - 3} more)" if len(found) > 3 else ""
    return "differs", "; ".join(found[:3]) + more


def files_of(folder: Path) -> set[str]:
    """Every file under ``folder``, relative to it."""
    return {path.relative_to(folder).as_posix() for path in folder.rglob("*") if path.is_file()}


def compare_folders(first: Path, second: Path, echo=print) -> dict[str, int]:
    """Compare every file of two folders, echoing one line each; the count of each verdict."""
    counts = {"identical": 0, "differs": 0, "only in one": 0, "skipped": 0}
    one, other = files_of(first), files_of(second)
    for relative in sorted(one | other):
        side = "first" if relative in one else "second"
        where = "" if relative in one and relative in other else f"only in the {side}"
        if (why := skipped_because(relative)) is not None:
            verdict, detail = "skipped", why + (f"; {where}" if where else "")
        elif where:
            verdict, detail = "only in one", where
        else:
            verdict, detail = compare_file(relative, first, second)
        counts[verdict] += 1
        echo(f"{verdict:<11} {relative}" + (f": {detail}" if detail else ""))
    return counts


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("first", type=Path, help="a study folder (before)")
    parser.add_argument("second", type=Path, help="the same study made another way (after)")
    parser.add_argument("--quiet", action="store_true", help="print only the files that are not identical")
    args = parser.parse_args(argv)
    for folder in (args.first, args.second):
        if not folder.is_dir():
            parser.error(f"{str(folder)!r} is not a folder")

    def echo(line: str) -> None:
        if not (args.quiet and line.startswith(("identical", "skipped"))):
            print(line)

    counts = compare_folders(args.first, args.second, echo)
    print(f"{counts['identical']} identical, {counts['differs']} differ, {counts['only in one']} in one folder only, "
          f"{counts['skipped']} skipped (ignored keys: {', '.join(sorted(IGNORED_KEYS))})")
    return 1 if counts["differs"] or counts["only in one"] else 0


if __name__ == "__main__":
    sys.exit(main())
