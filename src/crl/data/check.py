"""``crl data check``: validate schema, checksums, counts, ordering and pairing, naming each problem; a folder's
``stats.json`` (a packed file's ``stats`` attribute) is recomputed from the depth blocks the pairing check reads
anyway (no second pass)."""

from __future__ import annotations

import signal
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from crl.data import schema
from crl.data.manifest import (
    SHARDS_DIR,
    fingerprint_problem,
    foreign_shard_problem,
    layout_of,
    load_manifest,
    manifest_problems,
    packed_manifest,
)
from crl.data.shard import content_sha256, open_h5, sha256_of
from crl.data.stats import STATS_NAME, StatsAccumulator, read_stats, stats_disagreement
from crl.errors import UserError
from crl.files import is_temporary
from crl.interrupt import interrupt_at_safe_points, raise_if_interrupted
from crl.locks import lock_holder
from crl.pool import run_tasks
from crl.progress import StageProgress

BLOCK_ROWS = 1024


@dataclass
class CheckReport:
    path: Path
    problems: list[str] = field(default_factory=list)
    files_checked: int = 0
    rows_checked: int = 0

    @property
    def ok(self) -> bool:
        return not self.problems


def check(path: str | Path, workers: int = 1, show_progress: bool = False) -> CheckReport:
    """Check a dataset folder or packed file. Unreadable inputs raise UserError; damage is reported. A folder's
    shards are checked by ``workers`` processes (the same report whatever their number)."""
    path = Path(path)
    if path.is_dir() or not path.exists():
        return _check_folder(path, workers, show_progress)
    return _check_packed(path)


def dataset_bytes(path: str | Path) -> int:
    """Bytes on disk of a folder's shards or of a packed file (0 where there is nothing)."""
    path = Path(path)
    if path.is_file():
        return path.stat().st_size
    shards = path / SHARDS_DIR
    return sum(f.stat().st_size for f in shards.iterdir() if f.is_file()) if shards.is_dir() else 0


@dataclass
class _ShardCheck:
    """One listed shard's check, as a worker process returns it."""

    problems: list[str]
    files_checked: int
    rows_checked: int
    accumulator: StatsAccumulator | None


def _leave_ctrl_c_to_parent() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _check_shard_task(task: tuple[Path, dict, dict, bool], report_progress) -> _ShardCheck:
    """A pool task (``crl.pool.run_tasks``): the listed shard at ``path``, its statistics where ``with_stats``."""
    path, entry, manifest, with_stats = task
    accumulator = StatsAccumulator(manifest) if with_stats else None
    scratch = CheckReport(path)
    problems = _check_listed_shard(path, entry, manifest, scratch, accumulator)
    report_progress(1)
    return _ShardCheck(problems, scratch.files_checked, scratch.rows_checked, accumulator)


def _check_folder(folder: Path, workers: int = 1, show_progress: bool = False) -> CheckReport:
    manifest = load_manifest(folder)
    report = CheckReport(folder)
    report.problems += manifest_problems(manifest)
    if report.problems:  # the shards can't be checked against a manifest that doesn't say what they are
        return report
    report.problems += [p for p in [fingerprint_problem(manifest)] if p]
    listed = manifest["shards"]
    writer = lock_holder(folder)  # a collect under way writes shards before the manifest lists them
    if not manifest["complete"] or len(listed) != manifest["shard_count"]:
        report.problems.append(
            f"collection {'in progress (' + writer + ')' if writer else 'unfinished'}: {len(listed)} of "
            f"{manifest['shard_count']} shards complete"
        )
    # A manifest that does not match its own fingerprint may lack what the statistics read: said above, not checked.
    stored_stats, accumulator = _stored_stats(folder, manifest, report) if not report.problems else (None, None)
    entries = sorted(listed, key=lambda e: e["name"])
    tasks = [(folder / SHARDS_DIR / entry["name"], entry, manifest, accumulator is not None) for entry in entries]
    with StageProgress("data check", len(tasks), show=show_progress, unit="shards") as progress, \
            interrupt_at_safe_points():  # Ctrl-C: the workers finish their shard, nothing else starts
        checks = run_tasks(_check_shard_task, tasks, workers, progress.advance, worker_setup=_leave_ctrl_c_to_parent,
                           poll=raise_if_interrupted)
    next_episode = 0
    for entry, checked in zip(entries, checks):  # in shard order: the report and the statistics' sums alike
        if entry["first_episode"] != next_episode:
            report.problems.append(
                f"{entry['name']} starts at episode {entry['first_episode']}, expected {next_episode}"
            )
        next_episode = entry["first_episode"] + entry["episodes"]
        report.problems += checked.problems
        report.files_checked += checked.files_checked
        report.rows_checked += checked.rows_checked
        if accumulator is not None and checked.accumulator is not None:
            accumulator.merge(checked.accumulator)
    if writer is None:
        report.problems += _unlisted_files(folder / SHARDS_DIR, {e["name"] for e in listed})
    if manifest["complete"]:
        report.problems += _check_totals(manifest, sum(e["episodes"] for e in listed), sum(e["rows"] for e in listed))
    _check_stats(report, stored_stats, accumulator, f"{STATS_NAME} disagrees with the data",
                 f"rewrite it with crl data card {folder}")
    return report


def _check_stats(report: CheckReport, stored: dict | None, accumulator: StatsAccumulator | None, what: str,
                 fix: str) -> None:
    if accumulator is not None and not report.problems:  # damaged data makes every statistic differ: said above
        disagreement = stats_disagreement(stored, accumulator.result())
        if disagreement:
            report.problems.append(f"{what} ({disagreement}); {fix}")


def _stored_stats(path: Path, manifest: dict, report: CheckReport) -> tuple[dict | None, StatsAccumulator | None]:
    """The stored statistics (a folder's ``stats.json``, a packed file's attribute) and an accumulator to recompute
    them, or Nones where there are none to verify."""
    try:
        stored = read_stats(path)
    except UserError as error:
        report.problems.append(str(error))
        return None, None
    if stored is None or not manifest["complete"]:
        return stored, None
    return stored, StatsAccumulator(manifest)


def _check_listed_shard(path: Path, entry: dict, manifest: dict, report: CheckReport,
                        accumulator: StatsAccumulator | None = None) -> list[str]:
    name = entry["name"]
    if not path.is_file():
        return [f"{name} is missing"]
    size = path.stat().st_size
    if size < entry["bytes"]:
        return [f"{name} is truncated ({size} of {entry['bytes']} bytes)"]
    if size > entry["bytes"]:
        return [f"{name} is altered ({size} bytes, the manifest says {entry['bytes']})"]
    if sha256_of(path) != entry["sha256"]:
        return [f"{name} is altered (its sha256 differs from the manifest)"]
    return _check_file(path, name, manifest, entry["first_episode"], entry["episodes"], entry["rows"], report,
                       accumulator=accumulator)


def _unlisted_files(shards: Path, listed: set[str]) -> list[str]:
    problems = []
    for path in sorted(shards.glob("*")) if shards.is_dir() else []:
        if is_temporary(path.name):
            problems.append(f"{path.name} is a partial shard left by an interrupted collection")
        elif path.name not in listed:
            problems.append(f"{path.name} is in shards/ but not in the manifest")
    return problems


def _check_totals(manifest: dict, episodes: int, rows: int) -> list[str]:
    problems = []
    if episodes != manifest["episodes"]:
        problems.append(f"shards hold {episodes} episodes, the manifest says {manifest['episodes']}")
    if rows != manifest["rows"]:
        problems.append(f"shards hold {rows} rows, the manifest says {manifest['rows']}")
    return problems


def _check_packed(path: Path) -> CheckReport:
    manifest = packed_manifest(path)
    report = CheckReport(path)
    report.problems += manifest_problems(manifest)
    if report.problems:
        return report
    report.problems += [p for p in [fingerprint_problem(manifest)] if p]
    stored_stats, accumulator = _stored_stats(path, manifest, report) if not report.problems else (None, None)
    report.problems += _check_file(path, path.name, manifest, 0, manifest["episodes"], manifest["rows"], report,
                                   packed=True, accumulator=accumulator)
    _check_stats(report, stored_stats, accumulator, f"its {schema.ATTR_STATS} attribute disagrees with the data",
                 "pack its folder again")
    return report


def _check_file(path: Path, name: str, manifest: dict, first_episode: int, episodes: int, rows: int,
                report: CheckReport, packed: bool = False, accumulator: StatsAccumulator | None = None) -> list[str]:
    """Schema, counts, ordering and pairing of one HDF5 file against what the manifest expects; a packed
    file's content digest too, which it must carry (pack writes it before the file takes its name).
    ``accumulator`` gets the file's rows for the statistics."""
    try:
        with open_h5(path) as handle:  # which verifies the episode table's Fletcher-32
            problems = _check_open_file(handle, name, manifest, first_episode, episodes, rows, accumulator)
            if accumulator is not None and not problems:
                accumulator.add_rows(handle)
            if packed and schema.ATTR_CONTENT_SHA256 not in handle.attrs:
                problems.append(f"{name} has no {schema.ATTR_CONTENT_SHA256} attribute, so its contents can't be "
                                "verified; pack it again")
    except (OSError, KeyError, ValueError) as error:  # h5py's errors for damaged files and chunks
        reason = error.strerror if isinstance(error, OSError) and error.strerror else str(error).splitlines()[0]
        return [f"{name} cannot be read ({reason})"]
    report.files_checked += 1
    report.rows_checked += rows
    return problems


def _check_open_file(handle, name: str, manifest: dict, first_episode: int, episodes: int, rows: int,
                     accumulator: StatsAccumulator | None = None) -> list[str]:
    attrs = handle.attrs
    if attrs.get(schema.ATTR_FORMAT) != schema.FORMAT_NAME:
        return [f"{name} is not a {schema.FORMAT_NAME} file (format {attrs.get(schema.ATTR_FORMAT)!r})"]
    version = int(attrs.get(schema.ATTR_VERSION, -1))
    if version != manifest["version"]:
        return [f"{name} has schema version {version}, the manifest says {manifest['version']}"]
    problems = []
    if list(attrs.get(schema.ATTR_VARIANTS, [])) != list(manifest["variants"]):
        problems.append(f"{name} variants {list(attrs.get(schema.ATTR_VARIANTS, []))} differ from the manifest's")
    foreign = foreign_shard_problem(attrs, manifest)
    if foreign is not None:
        problems.append(f"{name} {foreign}")
    layout = layout_of(manifest)
    problems += _check_shapes(handle, name, layout, rows, episodes, version)
    if problems:
        return problems
    problems += _check_order(handle, name, first_episode, episodes)
    problems += _check_pairing(handle, name, rows, accumulator)
    if schema.has_final(version):
        problems += _check_final(handle, name)
    if schema.ATTR_CONTENT_SHA256 in attrs and attrs[schema.ATTR_CONTENT_SHA256] != content_sha256(handle, BLOCK_ROWS):
        problems.append(f"{name} is altered (its arrays' sha256 differs from its content_sha256 attribute)")
    return problems


def _check_shapes(handle, name: str, layout: schema.Layout, rows: int, episodes: int, version: int) -> list[str]:
    final_path = schema.label(schema.FINAL_GROUP, "episode")
    finals = handle[final_path].shape[0] if final_path in handle else 0  # checked against the rows later
    count = {"": rows, schema.EPISODES_GROUP: episodes, schema.FINAL_GROUP: finals}
    problems = []
    for group, fields in schema.groups(version):
        for array in fields:
            label, shape = schema.label(group, array.name), (count[group], *array.shape(layout))
            if label not in handle:
                problems.append(f"{name} lacks {label}")
                continue
            found = handle[label]
            if found.dtype != array.dtype or found.shape != shape:
                problems.append(f"{name} {label} is {found.dtype} {found.shape}, expected {array.dtype} {shape}")
            unit = found.attrs.get(schema.ATTR_UNIT)
            if schema.has_final(version) and unit != array.unit:  # version 1 had no units attributes
                problems.append(f"{name} {label} has unit {unit!r}, expected {array.unit!r}")
    return problems


def _check_final(handle, name: str) -> list[str]:
    """One final observation per UAV per episode, each naming that UAV's last row; d_min matches its frames."""
    episode, agent = handle["episode"][:], handle["agent"][:]
    last = np.flatnonzero(np.r_[(episode[1:] != episode[:-1]) | (agent[1:] != agent[:-1]), True])
    final = handle[schema.FINAL_GROUP]
    entries = {key: final[key][:] for key in ("episode", "agent", "row")}
    if not (np.array_equal(entries["row"], last) and np.array_equal(entries["episode"], episode[last])
            and np.array_equal(entries["agent"], agent[last])):
        return [f"{name} final observations do not match each UAV's last row ({len(entries['row'])} entries, "
                f"{len(last)} UAV episodes)"]
    depth = final["depth"][:]
    if not np.allclose(final["d_min"][:], schema.millimetres_to_metres(depth.reshape(*depth.shape[:2], -1).min(axis=2)),
                       atol=1e-4):
        return [f"{name} final d_min does not match its depth frames"]
    return []


def _check_order(handle, name: str, first_episode: int, episodes: int) -> list[str]:
    episode, agent, step = handle["episode"][:], handle["agent"][:], handle["step"][:]
    terminal, truncated = handle["terminal"][:], handle["truncated"][:]
    table = {key: handle[schema.EPISODES_GROUP][key][:] for key in ("episode", "row_start", "row_count")}
    problems = []
    expected = np.arange(first_episode, first_episode + episodes)
    if not np.array_equal(table["episode"], expected):
        problems.append(f"{name} episode table lists {_span(table['episode'])}, expected {_span(expected)}")
    if len(episode) == 0:
        return problems + ([f"{name} has no rows"] if episodes else [])
    # A run is one UAV in one episode: a new run starts where the episode or the agent changes.
    new_run = np.r_[True, (episode[1:] != episode[:-1]) | (agent[1:] != agent[:-1])]
    run_id = np.cumsum(new_run) - 1
    run_start = np.flatnonzero(new_run)
    same_episode = episode[1:] == episode[:-1]
    if np.any(episode[1:] < episode[:-1]) or np.any(same_episode & (agent[1:] < agent[:-1])):
        problems.append(f"{name} rows are not ordered by (episode, agent)")
    if not np.array_equal(step, np.arange(len(step)) - run_start[run_id]):
        problems.append(f"{name} steps do not count 0, 1, 2, ... within each UAV's episode")
    last_of_run = np.r_[new_run[1:], True]
    ends = terminal | truncated
    if not np.array_equal(ends, last_of_run):
        bad = int(np.flatnonzero(ends != last_of_run)[0])
        problems.append(f"{name} row {bad}: terminal/truncated must mark exactly each UAV's last row")
    if not set(np.unique(episode)) <= set(expected.tolist()):
        problems.append(f"{name} rows hold episodes {_span(np.unique(episode))}, expected {_span(expected)}")
    episode_start = np.flatnonzero(np.r_[True, episode[1:] != episode[:-1]])
    counts = np.diff(np.r_[episode_start, len(episode)])
    if (len(episode_start) != len(table["episode"]) or not np.array_equal(table["row_start"], episode_start)
            or not np.array_equal(table["row_count"], counts)):
        problems.append(f"{name} episode table row_start/row_count disagree with the rows")
    return problems


def _check_pairing(handle, name: str, rows: int, accumulator: StatsAccumulator | None = None) -> list[str]:
    """Every row holds one frame per variant, and d_min is the minimum of each variant's frame."""
    depth, d_min = handle["depth"], handle["d_min"]
    for start in range(0, rows, BLOCK_ROWS):
        block = depth[start:start + BLOCK_ROWS]
        if accumulator is not None:
            accumulator.add_depth(block)
        expected = schema.millimetres_to_metres(block.reshape(*block.shape[:2], -1).min(axis=2))
        bad = np.flatnonzero(~np.isclose(d_min[start:start + BLOCK_ROWS], expected, atol=1e-4).all(axis=1))
        if len(bad):
            return [f"{name} row {start + int(bad[0])}: d_min does not match its depth frames"]
    return []


def _span(values: np.ndarray) -> str:
    return "none" if len(values) == 0 else f"{int(values[0])}..{int(values[-1])} ({len(values)})"
