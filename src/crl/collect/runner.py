"""``collect(cfg)``: plan the shards, keep what is done, run the rest on processes or Ray.

Shard n holds episodes [n * episodes_per_shard, ...) whatever the number of workers, and each
episode is seeded from (seed, episode) alone, so any split of the work gives the same files.
The manifest is written before the first shard and after each one, so an interrupted run can
always be resumed by running the same command again.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from crl.collect.behaviour import BUILT_IN, behaviour_policy
from crl.collect.worker import ShardInfo, ShardTask, collect_shard, episode_seeds, finished_shard, layout_for
from crl.config import CollectConfig, to_dict, validate
from crl.data import schema
from crl.data.card import CardFields, card_exists, read_card_fields, remove_card, write_card
from crl.data.manifest import (
    MANIFEST_NAME,
    SHARDS_DIR,
    fingerprint,
    load_manifest,
    new_manifest,
    save_manifest,
    setting_differences,
)
from crl.data.row_index import remove_row_index
from crl.data.schema import COMPRESSIONS
from crl.data.shard import is_shard_name, sha256_of
from crl.errors import UserError, check_choice, disk_full_is_user_error
from crl.files import is_temporary, is_temporary_of, temporaries_of
from crl.interrupt import install_handler, interrupt_at_safe_points, raise_if_interrupted
from crl.locks import LOCK_NAME, folder_lock
from crl.pool import ray_session, run_tasks
from crl.progress import StageProgress
from crl.seeds import RULES
from crl.sim.env import check_sim

SEED_RULE = RULES["collect"]
logger = logging.getLogger(__name__)


@dataclass
class CollectResult:
    out: Path
    episodes: int
    rows: int
    shards_written: int
    shards_skipped: int
    """Shards found complete from an earlier run and left as they were."""
    rows_written: int
    seconds: float
    bytes_on_disk: int

    @property
    def rows_per_second(self) -> float:
        return self.rows_written / max(self.seconds, 1e-9)

    def summary(self) -> str:
        return (f"{self.out}: {self.episodes} episodes, {self.rows} rows in "
                f"{self.shards_written + self.shards_skipped} "
                f"shards ({self.shards_skipped} kept from before), {self.bytes_on_disk / 2**20:.1f} MiB; "
                f"wrote {self.rows_written} rows in {self.seconds:.1f} s ({self.rows_per_second:.0f} rows/s)")


def collect(cfg: CollectConfig, show_progress: bool = True) -> CollectResult:
    validate(cfg)
    check_sim(cfg.sim, cfg.variants)
    check_choice("compression", cfg.compression, COMPRESSIONS)
    # The first variant is the one flown; the sim config stored with the data says so too.
    config = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, shape=cfg.variants[0]))
    behaviour_policy(config.policy, config.sim)  # refuse a bad policy before any work
    folder = Path(config.out)
    kept = "complete shards are kept: free some space and rerun the same command to resume"
    # config.out, not folder: Path("") is ".", and folder_lock refuses an empty --out only as the string it was given
    with (folder_lock(config.out, "dataset folder", allow_read_only=True) as writable,
          disk_full_is_user_error(folder, kept)):
        return _collect_locked(config, folder, writable, show_progress)


def _collect_locked(config: CollectConfig, folder: Path, writable: bool, show_progress: bool) -> CollectResult:
    settings = to_dict(config)
    policy_sha256 = sha256_of(config.policy) if config.policy not in BUILT_IN else None
    tasks = plan_shards(config, fingerprint(settings, policy_sha256))
    seeds = {"base": config.seed, "rule": SEED_RULE,
             "episodes": [list(episode_seeds(config.seed, k)) for k in range(config.episodes)]}
    manifest = new_manifest(settings, layout_for(config), seeds, len(tasks), policy_sha256)
    manifest, on_disk = prepare_folder(folder, manifest, config.overwrite, writable)

    done, pending = sort_out_shards(tasks, manifest["shards"], delete=writable)
    skipped = len(done)
    if not writable and (pending or on_disk is None):
        raise UserError(f"can't finish the dataset in {str(folder)!r}: its folder is read-only "
                        f"({len(pending)} of {len(tasks)} shards to write)")

    def record(info: ShardInfo | None = None) -> None:
        nonlocal on_disk
        if info is not None:
            done[info.name] = info
        manifest["shards"] = [done[name].manifest_entry() for name in sorted(done)]
        manifest["rows"] = sum(info.rows for info in done.values())
        manifest["complete"] = len(done) == len(tasks)
        if writable and manifest != on_disk:  # a finished dataset is left untouched (it may be on read-only media)
            save_manifest(folder, manifest)
            on_disk = json.loads(json.dumps(manifest))

    record()  # the manifest exists before the first new shard (and shards/ itself) does
    kept = CardFields()
    if pending and writable:
        try:
            kept = read_card_fields(folder)  # the licence and author given to `crl data card` describe the data still
        except UserError as error:  # front matter that is not YAML: the new card starts without them, said once
            logger.warning("the dataset card's licence and author were not kept: %s", error)
        remove_card(folder)  # the data is about to change; a card never describes other data

    start = time.perf_counter()
    with (interrupt_at_safe_points(),
          CollectProgress(config.episodes, sum(i.episodes for i in done.values()), show_progress) as progress):
        if config.backend == "ray":
            def record_ray_shard(info: ShardInfo) -> None:  # Ray reports whole shards, not episodes
                progress.add(info.episodes, info.rows)
                record(info)

            run_on_ray(pending, config, record_ray_shard)
        else:
            run_on_processes(pending, config.workers, progress.advance_episode, record)
    seconds = time.perf_counter() - start
    if writable and manifest["complete"] and (pending or not card_exists(folder)):
        write_dataset_card(folder, kept)
    return CollectResult(folder, config.episodes, manifest["rows"], len(pending), skipped, progress.rows_written,
                         seconds, sum(info.bytes for info in done.values()))


def write_dataset_card(folder: Path, fields: CardFields | None = None) -> None:
    """The card of a finished dataset; a README or stats.json that a user put there is left as it is, said once."""
    try:
        write_card(folder, fields)
    except UserError as error:
        logger.warning("no dataset card written: %s", error)


def plan_shards(config: CollectConfig, data_fingerprint: str) -> list[ShardTask]:
    per_shard = config.episodes_per_shard
    return [ShardTask(config, data_fingerprint, config.out, index, first, min(per_shard, config.episodes - first))
            for index, first in enumerate(range(0, config.episodes, per_shard))]


def sort_out_shards(tasks: list[ShardTask], listed: list[dict],
                    delete: bool = True) -> tuple[dict[str, ShardInfo], list[ShardTask]]:
    """Complete shards to keep (by name) and the tasks still to run.

    A shard on disk is kept if its attributes match its task and its bytes match the manifest
    (or the manifest missed it: killed between rename and manifest update); anything else there
    is deleted (when ``delete``) and made again, identically.
    """
    entries = {entry.get("name"): entry for entry in listed if isinstance(entry, dict)}
    done, pending = {}, []
    for task in tasks:
        info = finished_shard(task, entries.get(task.path.name))
        if info is not None:
            done[info.name] = info
        else:
            if delete:
                task.path.unlink(missing_ok=True)
            pending.append(task)
    return done, pending


def prepare_folder(folder: Path, manifest: dict, overwrite: bool, writable: bool = True) -> tuple[dict, dict | None]:
    """Make ``folder`` ready: new, started over (``overwrite``) or resumed with the same settings.

    Returns the manifest to keep (the new one, or the existing one when resuming) and the
    manifest on disk (None if there is none). Only this process writes here (it holds the lock),
    so partial files are leftovers of an interrupted run, never another writer's.
    """
    has_manifest = (folder / MANIFEST_NAME).is_file()
    if overwrite and not writable:
        raise UserError(f"can't --overwrite {str(folder)!r}: its folder is read-only")
    if not has_manifest and not only_collect_leftovers(folder):
        raise UserError(f"--out {str(folder)!r} holds files but no {MANIFEST_NAME}; choose a new or empty folder")
    if writable and (overwrite or not has_manifest):
        start_over(folder, has_manifest)
        return manifest, None
    if writable:  # partial shards and manifests of an interrupted run
        shards = folder / SHARDS_DIR
        for leftover in [*(p for p in (shards.iterdir() if shards.is_dir() else ()) if is_temporary(p.name)),
                         *temporaries_of(folder / MANIFEST_NAME)]:
            leftover.unlink()
    if not has_manifest:
        return manifest, None
    existing = load_manifest(folder)
    if existing.get("episodes", 0) > manifest["episodes"]:
        raise UserError(
            f"{str(folder)!r} holds {existing['episodes']} episodes, more than --episodes {manifest['episodes']}; "
            "give at least as many to resume or extend it, or --overwrite to start over")
    if existing.get("fingerprint") != manifest["fingerprint"]:
        changes = setting_differences(existing.get("config", {}), manifest["config"])
        if existing.get("policy_sha256") != manifest["policy_sha256"]:
            changes.append("the policy checkpoint's contents")
        raise UserError(
            f"{str(folder)!r} holds a dataset collected with other settings ({'; '.join(changes[:4]) or 'format'}); "
            "rerun with --overwrite to start over, or choose another --out"
        )
    shards = existing.get("shards", [])
    return {**manifest, "created": existing.get("created", manifest["created"]),
            "shards": shards if isinstance(shards, list) else []}, existing


def start_over(folder: Path, has_manifest: bool) -> None:
    """Delete what crl wrote in ``folder``, by its records: the shards its manifest lists, what a collection writes
    before listing them (its shard names and partial files), the manifest and the card. A ``manifest.json`` that is
    not crl's is refused, and nothing else in the folder or in ``shards/`` (a user's notes) is touched."""
    listed: set[str] = set()
    if has_manifest:
        try:
            existing = json.loads((folder / MANIFEST_NAME).read_text())
        except (OSError, ValueError):
            existing = None
        if not isinstance(existing, dict) or existing.get("format") != schema.FORMAT_NAME:
            raise UserError(f"--out {str(folder)!r} holds a {MANIFEST_NAME} that crl did not write, so crl deletes "
                            "nothing there, --overwrite or not; choose a new or empty folder")
        shards = existing.get("shards")
        listed = {entry.get("name") for entry in shards if isinstance(entry, dict)} \
            if isinstance(shards, list) else set()
    shards_dir = folder / SHARDS_DIR
    for path in sorted(shards_dir.iterdir()) if shards_dir.is_dir() else ():
        if path.is_file() and (path.name in listed or is_shard_name(path.name) or is_temporary(path.name)):
            path.unlink()
    with contextlib.suppress(OSError):
        shards_dir.rmdir()  # kept where a user's file is still in it
    for stale in [folder / MANIFEST_NAME, *temporaries_of(folder / MANIFEST_NAME)]:
        stale.unlink(missing_ok=True)
    remove_card(folder)
    remove_row_index(folder)


def only_collect_leftovers(folder: Path) -> bool:
    """True for a missing or empty folder, or one holding only what a collection killed before its
    first manifest leaves: the lock file, an empty ``shards/`` or partial shards in it."""
    if not folder.is_dir():
        return True
    for path in folder.iterdir():
        if path.name == LOCK_NAME or is_temporary_of(path.name, MANIFEST_NAME):
            continue
        if path.name == SHARDS_DIR and path.is_dir() and all(is_temporary(p.name) for p in path.iterdir()):
            continue
        return False
    return True


class CollectProgress(StageProgress):
    """Episodes collected, with rows and rows/s of this run."""

    def __init__(self, episodes: int, already_done: int, show: bool):
        super().__init__("collect", episodes, already_done, show)
        self.rows_written = 0

    def advance_episode(self, rows: int) -> None:
        self.add(1, rows)

    def add(self, episodes: int, rows: int) -> None:
        self.rows_written += rows
        rate = self.rows_written / max(time.perf_counter() - self._start, 1e-9)
        self.advance(episodes, f"{self.rows_written} rows, {rate:.0f} rows/s")


# ---------------------------------------------------------------- backends


def _start_worker() -> None:
    install_handler()  # Ctrl-C reaches the whole process group: workers stop at a safe point too


def run_on_processes(tasks: list[ShardTask], workers: int, on_episode: Callable[[int], None],
                     on_shard: Callable[[ShardInfo], None]) -> None:
    """Shard tasks in ``workers`` processes (in this process for one worker)."""
    run_tasks(collect_shard, tasks, workers, on_episode, lambda index, info: on_shard(info),
              worker_setup=_start_worker, poll=raise_if_interrupted)


def run_on_ray(tasks: list[ShardTask], config: CollectConfig, on_shard: Callable[[ShardInfo], None]) -> None:
    """The same shard tasks as Ray tasks; retries are safe because a task skips a complete shard."""
    with ray_session(config.ray_address, config.workers) as ray:
        remote = ray.remote(num_cpus=1, max_retries=3)(collect_shard)
        running = [remote.remote(task) for task in tasks]
        while running:
            finished, running = ray.wait(running, num_returns=1, timeout=0.2)
            raise_if_interrupted()
            if finished:
                on_shard(ray.get(finished[0]))
