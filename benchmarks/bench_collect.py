"""Paired collection, storage and reading, each measured against its baseline in this run.

(a) render-only limit: bare depth renders, one per variant per UAV, at the poses of the same
    scripted episodes, with nothing else (no physics, policy, bookkeeping or writing): rows/s;
(b) ``crl.collect.collect`` with 1 and 2 workers on the same settings: paired rows/s;
    prints b1/a (target >= 0.7) and b2/b1 (target >= 1.7 on two free cores);
(c) bytes per row on disk against the raw arrays, and the depth compression options on this
    real depth (ratio, write MB/s, read MB/s of raw depth), per weather;
(d) ``PairedDepthDataset`` stacks/s through a shuffled DataLoader with 0 and 2 workers.

    python benchmarks/bench_collect.py [--episodes 24] [--uavs 8] [--image-size 84]

The machine's load average is printed too: on a shared 2-core machine, 2-worker numbers are
only as good as the second core is free. torch is imported only for (d), so the collection
workers (spawned processes that re-import this file) start as they would under ``crl collect``.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np

from crl.collect import collect
from crl.collect.worker import episode_seeds
from crl.config import CollectConfig, SimConfig, build
from crl.data import info, schema
from crl.data.shard import open_h5
from crl.policy_source import make_policy
from crl.sim import MultiUAVEnv


def render_only_rows_per_second(sim: SimConfig, variants: list[str], episodes: int, seed: int) -> tuple[float, float]:
    """(rows per wall second, rows per CPU second) if collection did nothing but render each
    variant for every flying UAV."""
    env = MultiUAVEnv(sim)
    rendered_rows, wall, cpu = 0, 0.0, 0.0
    for episode in range(episodes):
        reset_seed, policy_seed = episode_seeds(seed, episode)
        obs = env.reset(seed=reset_seed)
        policy = make_policy("scripted", sim, policy_seed)
        scenes = [env._render_scene(name) for name in variants]
        while env.active.any():
            flying = np.flatnonzero(env.active)
            wall_start, cpu_start = time.perf_counter(), time.process_time()
            views = env.camera.view_matrices(env.state.position, env.state.euler)
            for scene in scenes:
                scene.sync(env.state.position, env.state.euler, env.active, env._pose_version)
                for agent in flying:
                    env.camera.to_depth(scene.zbuffer(views[agent], env.camera.projection))
            wall += time.perf_counter() - wall_start
            cpu += time.process_time() - cpu_start
            rendered_rows += len(flying)
            obs, _, _, truncated, _ = env.step(policy.act(obs))
            if truncated.any():
                break
    env.close()
    return rendered_rows / wall, rendered_rows / cpu


def collect_rows_per_second(config: CollectConfig, workers: int, folder: Path) -> tuple[float, float, Path]:
    """(rows per wall second, rows per CPU second of this process, dataset folder); the CPU
    figure means something for one worker, which runs in this process."""
    out = folder / f"workers{workers}"
    cpu_start = time.process_time()
    result = collect(dataclasses.replace(config, out=str(out), workers=workers), show_progress=False)
    return result.rows_per_second, result.rows_written / (time.process_time() - cpu_start), out


COMPRESSION_OPTIONS = {
    "gzip-4 + shuffle (default)": {"compression": "gzip", "compression_opts": 4, "shuffle": True},
    "gzip-1 + shuffle": {"compression": "gzip", "compression_opts": 1, "shuffle": True},
    "gzip-4, no shuffle": {"compression": "gzip", "compression_opts": 4},
    "lzf + shuffle": {"compression": "lzf", "shuffle": True},
}


def compression_table(depth: np.ndarray, chunk_rows: int, folder: Path) -> list[tuple[str, float, float, float]]:
    """(name, ratio, write MB/s, read MB/s) per option, on ``depth`` [rows, V, H, W] uint16."""
    options = dict(COMPRESSION_OPTIONS)
    try:
        import hdf5plugin

        options["blosc-zstd-5 + bitshuffle"] = hdf5plugin.Blosc(cname="zstd", clevel=5,
                                                                shuffle=hdf5plugin.Blosc.BITSHUFFLE)
        options["blosc-zstd-5 + shuffle"] = hdf5plugin.Blosc(cname="zstd", clevel=5, shuffle=hdf5plugin.Blosc.SHUFFLE)
        options["blosc-lz4 + bitshuffle"] = hdf5plugin.Blosc(cname="lz4", clevel=5, shuffle=hdf5plugin.Blosc.BITSHUFFLE)
    except ImportError:
        print("  (hdf5plugin not installed: Blosc/Zstd rows left out; pip install 'crl[blosc]')")
    options["none"] = {}
    megabytes = depth.nbytes / 1e6
    rows = []
    for name, keywords in options.items():
        path = folder / "compression.h5"
        start = time.perf_counter()
        with h5py.File(path, "w") as handle:
            handle.create_dataset("depth", data=depth, chunks=(chunk_rows, *depth.shape[1:]), fletcher32=True,
                                  **keywords)
        write = time.perf_counter() - start
        size = path.stat().st_size
        start = time.perf_counter()
        with open_h5(path) as handle:
            assert np.array_equal(handle["depth"][:], depth)
        read = time.perf_counter() - start
        rows.append((name, depth.nbytes / size, megabytes / write, megabytes / read))
    return rows


def reader_stacks_per_second(folder: Path, workers: int, items: int) -> float:
    import torch

    from crl.data import PairedDepthDataset

    torch.set_num_threads(1)
    dataset = PairedDepthDataset(folder, stack=4, split="all")
    sampler = torch.utils.data.RandomSampler(dataset, replacement=True, num_samples=items,
                                             generator=torch.Generator().manual_seed(0))
    loader = torch.utils.data.DataLoader(dataset, batch_size=32, sampler=sampler, num_workers=workers)
    start = time.perf_counter()
    count = sum(len(batch["depth"]) for batch in loader)
    return count / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=24,
                        help="Fewer make worker start-up (~1 s) dominate the 2-worker figure.")
    parser.add_argument("--uavs", type=int, default=8)
    parser.add_argument("--image-size", type=int, default=84)
    parser.add_argument("--variants", default="cube,sphere")
    parser.add_argument("--weathers", default="clear,rain", help="Weathers whose depth the compression table uses.")
    parser.add_argument("--reader-items", type=int, default=4000)
    args = parser.parse_args()
    variants = args.variants.split(",")
    config = build(CollectConfig, "cpu", episodes=args.episodes, episodes_per_shard=1, variants=variants,
                   **{"sim.num_uavs": args.uavs, "sim.image_size": args.image_size})
    config = dataclasses.replace(config, sim=dataclasses.replace(config.sim, shape=variants[0]))
    print(f"{args.episodes} episodes, {args.uavs} UAVs, {args.image_size} px, variants {','.join(variants)}; "
          f"load average before: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")

    with tempfile.TemporaryDirectory() as temp:
        folder = Path(temp)
        limit, limit_cpu = render_only_rows_per_second(config.sim, variants, args.episodes, config.seed)
        one, one_cpu, one_folder = collect_rows_per_second(config, 1, folder)
        two, _, _ = collect_rows_per_second(config, 2, folder)
        print("\n(a, b) paired collection (per CPU second: what other jobs on the machine can't skew)")
        print(f"  render-only limit ({len(variants)} renders/row): {limit:8.1f} rows/s   {limit_cpu:8.1f} rows/CPU-s")
        print(f"  collect, 1 worker:                {one:8.1f} rows/s   {one_cpu:8.1f} rows/CPU-s   "
              f"{one / limit:.2f} (wall) {one_cpu / limit_cpu:.2f} (CPU) of the limit (target >= 0.7)")
        print(f"  collect, 2 workers:               {two:8.1f} rows/s   {two / one:.2f}x one worker (target >= 1.7)")

        summary = info(one_folder)
        rows = summary.manifest["rows"]
        print("\n(c) storage")
        print(f"  {rows} rows: {summary.bytes_on_disk / rows:.0f} B/row on disk, "
              f"raw {summary.raw_bytes / rows:.0f} B/row "
              f"-> {summary.compression_ratio:.2f}x ({summary.depth_compression_ratio:.2f}x on depth alone)")
        layout = schema.Layout(tuple(variants), args.image_size, args.uavs, config.sim.num_obstacles)
        for weather in args.weathers.split(","):
            weather_config = dataclasses.replace(config, episodes=min(args.episodes, 3),
                                                 sim=dataclasses.replace(config.sim, weather=weather))
            _, _, weather_folder = collect_rows_per_second(weather_config, 1, folder / weather)
            with open_h5(weather_folder / "shards" / "shard-00000.h5") as handle:
                depth = handle["depth"][:]
            print(f"  depth compression, {weather} ({len(depth)} rows, {depth.nbytes / 1e6:.1f} MB raw):")
            print(f"    {'option':30s} {'ratio':>6s} {'write MB/s':>11s} {'read MB/s':>10s}")
            for name, ratio, write, read in compression_table(depth, schema.rows_per_chunk(layout), folder):
                print(f"    {name:30s} {ratio:6.2f} {write:11.1f} {read:10.1f}")

        serial = reader_stacks_per_second(one_folder, 0, args.reader_items)
        parallel = reader_stacks_per_second(one_folder, 2, args.reader_items)
        print("\n(d) reader, shuffled stacks of 4 frames x variants")
        print(f"  DataLoader 0 workers: {serial:8.0f} stacks/s")
        print(f"  DataLoader 2 workers: {parallel:8.0f} stacks/s   {parallel / serial:.2f}x")
    print(f"\nload average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
