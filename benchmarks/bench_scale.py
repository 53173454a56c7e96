"""Scale: the same steps on a small and a large paired dataset, collected here, and their ratios.

For each of ``--rows-small`` and ``--rows-large`` rows (84 px, variants cube, sphere and none, the cpu preset's
world, ``--workers`` collection processes) it measures

(a) ``crl collect`` rows/s and the peak RSS of collect, ``crl data check``, ``crl data info``, ``crl data pack``
    and a ``--pretrain-steps`` pretrain, each run as a subprocess (peak RSS: the largest resident set of any one
    process of its tree, ``ru_maxrss`` from ``os.wait4`` in a small launcher);
(b) ``data check`` and ``data pack`` seconds per GB against the disk's sequential read speed, measured here on the
    dataset's own shards (every file is dropped from the page cache before each timed read: ``posix_fadvise``);
(c) pretraining's first-batch latency (opening the ``PairedDataModule`` and drawing its first training batch);
(d) DataLoader stacks/s with 0, 1 and 2 workers (full shuffle, as ``crl pretrain`` reads), the decompress limit
    (stacks/s if every stored chunk is decompressed exactly once: a sequential read of the depth) and each
    shuffled reader's share of it: the full shuffle (``EpochShuffle``) and the chunk-aware ``BlockShuffle``.

Every figure is printed for both sizes with the large/small ratio. The large dataset takes long (a million rows
on 2 free cores: ~45 min to collect, ~1.5 h for every figure, 5 GB of shards and as much again
while the packed copy is written); ``--keep`` leaves the datasets in ``--work`` and a rerun with the same sizes
reuses complete ones (collect resumes).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

VARIANTS = "cube,sphere,none"
ROWS_PER_EPISODE_GUESS = 300  # 8 UAVs of the cpu preset's world; the small run measures it for the large one
ROWS_MARGIN = 1.08
"""Episodes for the large run are sized on the small run's rows per episode times this: episode lengths vary, and a
run sized at 1.0 on 20,427 rows (305 per episode) reached 953,005 rows of the million asked (291 per episode)."""


# Runs the command and writes its peak RSS (kB): a child forked from this big process would count this process's
# pages as its own until it execs, so the command is started from this small launcher instead.
# Its CPU time (user + system, the worker processes it waited for included) is written beside it: rows per CPU
# second do not change when something else shares the machine, rows per wall second do.
RSS_LAUNCHER = ("import os, subprocess, sys; child = subprocess.Popen(sys.argv[2:]); _, status, usage = "
                "os.wait4(child.pid, 0); open(sys.argv[1], 'w').write(f'{usage.ru_maxrss} "
                "{usage.ru_utime + usage.ru_stime}'); sys.exit(os.waitstatus_to_exitcode(status))")


def run_measured(command: list[str]) -> tuple[float, float, float]:
    """(seconds, peak RSS in MB, CPU seconds) of ``command`` as a subprocess; its output is kept only if it fails."""
    with tempfile.TemporaryDirectory() as folder, tempfile.TemporaryFile() as output:
        peak = Path(folder) / "maxrss"
        start = time.perf_counter()
        done = subprocess.run([sys.executable, "-c", RSS_LAUNCHER, str(peak), *command], stdout=output,
                              stderr=subprocess.STDOUT)
        seconds = time.perf_counter() - start
        if done.returncode != 0:
            output.seek(0)
            sys.exit(f"{' '.join(command)} failed ({done.returncode}):\n{output.read().decode()[-3000:]}")
        kilobytes, cpu = peak.read_text().split()
        return seconds, int(kilobytes) / 1024, float(cpu)  # ru_maxrss is in kB on Linux


def drop_from_cache(paths: list[Path]) -> None:
    for path in paths:
        descriptor = os.open(path, os.O_RDONLY)
        try:
            os.fsync(descriptor)
            os.posix_fadvise(descriptor, 0, 0, os.POSIX_FADV_DONTNEED)
        finally:
            os.close(descriptor)


def sequential_read_mb_per_second(paths: list[Path], block: int = 8 << 20) -> float:
    drop_from_cache(paths)
    total, start = 0, time.perf_counter()
    for path in paths:
        with open(path, "rb", buffering=0) as handle:
            while chunk := handle.read(block):
                total += len(chunk)
    return total / 1e6 / (time.perf_counter() - start)


def shard_files(folder: Path) -> list[Path]:
    manifest = json.loads((folder / "manifest.json").read_text())
    return [folder / "shards" / entry["name"] for entry in manifest["shards"]]


def decompress_limit(folder: Path, max_rows: int, block_rows: int = 1024) -> float:
    """Stacks/s if every chunk is decompressed once: depth read front to back (one row serves one stack)."""
    from crl.data.shard import open_h5

    rows, start = 0, time.perf_counter()
    for path in shard_files(folder):
        with open_h5(path) as handle:
            depth = handle["depth"]
            for first in range(0, depth.shape[0], block_rows):
                rows += len(depth[first:first + block_rows])
                if rows >= max_rows:
                    return rows / (time.perf_counter() - start)
    return rows / (time.perf_counter() - start)


def loader_stacks_per_second(folder: Path, workers: int, items: int, batch_size: int, block_rows: int) -> float:
    """Training stacks/s of the ``PairedDataModule``'s shuffled loader once every worker has delivered a batch (worker
    start-up and file opening are the first-batch latency's share)."""
    from crl.pretrain.datamodule import PairedDataModule

    data = PairedDataModule(str(folder), None, batch_size=batch_size, num_workers=workers, persistent_workers=False,
                            shuffle_block_rows=block_rows)
    batches = iter(data.train_dataloader())
    for _ in range(max(1, 2 * workers)):
        next(batches)
    count, start = 0, time.perf_counter()
    for batch in batches:
        count += len(batch["depth"])
        if count >= items:
            break
    return count / (time.perf_counter() - start)


def first_batch_seconds(folder: Path, batch_size: int) -> float:
    from crl.pretrain.datamodule import PairedDataModule

    drop_from_cache(shard_files(folder))
    start = time.perf_counter()
    data = PairedDataModule(str(folder), None, batch_size=batch_size, num_workers=0)
    next(iter(data.train_dataloader()))
    return time.perf_counter() - start


class SavedFigures(dict):
    """The figures so far, rewritten to ``path`` at each new one: a long run that dies keeps what it measured."""

    def __init__(self, path: Path):
        super().__init__()
        self.path = path

    def __setitem__(self, name: str, value: float) -> None:
        super().__setitem__(name, value)
        self.path.write_text(json.dumps(self, indent=1))


def measure(folder: Path, episodes: int, args) -> dict[str, float]:
    crl = [sys.executable, "-m", "crl"]
    figures = SavedFigures(folder.with_suffix(".json"))
    seconds, figures["collect peak RSS (MB)"], cpu = run_measured(
        crl + ["collect", "--preset", "cpu", "--out", str(folder), "--episodes", str(episodes), "--workers",
               str(args.workers), "--variants", VARIANTS, "--seed", str(args.seed), "-q"])
    manifest = json.loads((folder / "manifest.json").read_text())
    files = shard_files(folder)
    gigabytes = sum(path.stat().st_size for path in files) / 1e9
    figures["rows"], figures["shards"], figures["GB on disk"] = manifest["rows"], len(files), gigabytes
    figures["collect rows/s"] = manifest["rows"] / seconds
    figures["collect rows per CPU second"] = manifest["rows"] / cpu
    disk = sequential_read_mb_per_second(files)
    figures["disk sequential read (MB/s)"] = disk
    disk_s_per_gb = 1000 / disk

    drop_from_cache(files)
    seconds, figures["data check peak RSS (MB)"], _ = run_measured(crl + ["data", "check", str(folder)])
    figures["data check s/GB"] = seconds / gigabytes
    figures["data check / sequential read"] = figures["data check s/GB"] / disk_s_per_gb
    seconds, figures["data info peak RSS (MB)"], _ = run_measured(crl + ["data", "info", str(folder)])
    figures["data info s"] = seconds
    packed = folder.with_suffix(".h5")
    packed.unlink(missing_ok=True)
    drop_from_cache(files)
    seconds, figures["data pack peak RSS (MB)"], _ = run_measured(crl + ["data", "pack", str(folder), str(packed)])
    figures["data pack s/GB"] = seconds / gigabytes
    figures["data pack / sequential read"] = figures["data pack s/GB"] / disk_s_per_gb
    packed.unlink()

    run = folder.with_name(folder.name + "-pretrain")
    shutil.rmtree(run, ignore_errors=True)
    seconds, figures["pretrain peak RSS (MB)"], _ = run_measured(
        crl + ["pretrain", str(folder), "--preset", "cpu", "--out", str(run), "--max-steps", str(args.pretrain_steps),
               "--max-epochs", "-1", "--batch-size", str(args.batch_size), "-q"])
    figures[f"pretrain {args.pretrain_steps} steps (s)"] = seconds
    shutil.rmtree(run, ignore_errors=True)
    figures["first-batch latency (s)"] = first_batch_seconds(folder, args.batch_size)

    for workers in (0, 1, 2):
        figures[f"DataLoader {workers} workers (stacks/s)"] = loader_stacks_per_second(
            folder, workers, args.reader_items, args.batch_size, 1)
    limit = decompress_limit(folder, args.limit_rows)
    figures["decompress limit (stacks/s)"] = limit
    figures["full shuffle: share of the limit"] = figures["DataLoader 0 workers (stacks/s)"] / limit
    for workers in (0, 2):
        figures[f"BlockShuffle({args.block_rows}) {workers} workers (stacks/s)"] = loader_stacks_per_second(
            folder, workers, args.reader_items, args.batch_size, args.block_rows)
    figures["BlockShuffle: share of the limit"] = figures[f"BlockShuffle({args.block_rows}) 0 workers (stacks/s)"] \
        / limit
    return figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rows-small", type=int, default=20_000)
    parser.add_argument("--rows-large", type=int, default=1_000_000)
    parser.add_argument("--workers", type=int, default=2, help="Collection processes.")
    parser.add_argument("--pretrain-steps", type=int, default=200)
    parser.add_argument("--batch-size", type=int, default=128, help="Pretrain and DataLoader batch (the cpu preset's).")
    parser.add_argument("--reader-items", type=int, default=3000, help="Stacks drawn per DataLoader measurement.")
    parser.add_argument("--limit-rows", type=int, default=20_000, help="Rows read sequentially for the limit.")
    parser.add_argument("--block-rows", type=int, default=8, help="BlockShuffle's rows per block.")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--small-figures", type=Path, default=None,
                        help="The small dataset's figures from an earlier run with the same settings (its small.json "
                             "in --work) instead of measuring them again.")
    parser.add_argument("--work", type=Path, default=None, help="Folder for the datasets (default: a temporary one).")
    parser.add_argument("--keep", action="store_true", help="Keep the datasets in --work.")
    args = parser.parse_args()

    import torch

    torch.set_num_threads(1)
    work = args.work or Path(tempfile.mkdtemp(prefix="bench_scale-"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        if args.small_figures is not None:
            small = json.loads(args.small_figures.read_text())
        else:
            small = measure(work / "small", math.ceil(args.rows_small / ROWS_PER_EPISODE_GUESS), args)
        rows_per_episode = small["rows"] / math.ceil(args.rows_small / ROWS_PER_EPISODE_GUESS)
        large = measure(work / "large", math.ceil(ROWS_MARGIN * args.rows_large / rows_per_episode), args)
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
    print(f"\nbench_scale: {int(small['rows'])} vs {int(large['rows'])} rows, 84 px, variants {VARIANTS}, "
          f"{args.workers} collect workers, batch {args.batch_size}, {os.cpu_count()} CPUs, load average "
          f"{os.getloadavg()[0]:.1f} at the end")
    width = max(map(len, small))
    print(f"  {'figure':<{width}}  {'small':>12}  {'large':>12}  {'large/small':>11}")
    for name in small:
        ratio = large[name] / small[name] if small[name] else float("nan")
        print(f"  {name:<{width}}  {small[name]:12.4g}  {large[name]:12.4g}  {ratio:11.2f}")


if __name__ == "__main__":
    main()
