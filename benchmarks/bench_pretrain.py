"""Pretraining input pipeline: is the HDF5 DataModule ever the bottleneck?

Measured in one run on this machine, same model, same optimiser, same batch size:
(a) training pairs/s with batches from the real ``PairedDataModule`` (HDF5 shards, lazy
    per-worker handles), for each DataLoader setting in ``--workers`` x ``--prefetch``;
(b) the same loop fed from batches already in memory (tensors, no I/O, no decoding);
(c) the loader alone (pairs/s with no training), to show the headroom a faster device needs.
Prints a/b per setting (target >= 0.9) and which settings reach it.

    python benchmarks/bench_pretrain.py data/cpu30 [--steps 8] [--batch-size 128] [--workers 0,1,2]
"""

from __future__ import annotations

import argparse
import itertools
import time

import torch

from crl.config import PretrainConfig
from crl.nets import EncoderSpec
from crl.pretrain.datamodule import PairedDataModule
from crl.pretrain.module import PretrainModule


def train_pairs_per_second(module: PretrainModule, batches, steps: int, warmup: int = 1) -> float:
    """Pairs/s of full training steps (forward, backward, Adam) over ``batches``."""
    optimiser = module.configure_optimizers()
    iterator = iter(batches)
    pairs, start = 0, None
    for step in range(warmup + steps):
        if step == warmup:
            start = time.perf_counter()
        depth = next(iterator)["depth"]
        loss = module.losses(depth)["loss"]
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()
        if step >= warmup:
            pairs += len(depth)
    return pairs / (time.perf_counter() - start)


def loader_pairs_per_second(loader, batches: int) -> float:
    iterator = iter(loader)
    next(iterator)  # worker start-up is not throughput
    start, pairs = time.perf_counter(), 0
    for _ in range(batches):
        pairs += len(next(iterator)["depth"])
    return pairs / (time.perf_counter() - start)


def forever(loader):
    """Batches across epoch ends, as a Trainer would draw them."""
    while True:
        yield from loader


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("data", help="dataset folder or packed .h5 (e.g. from crl collect --preset cpu)")
    parser.add_argument("--steps", type=int, default=8, help="timed training steps per measurement")
    parser.add_argument("--batch-size", type=int, default=PretrainConfig.batch_size)
    parser.add_argument("--workers", default="0,1,2", help="comma list of DataLoader num_workers to try")
    parser.add_argument("--prefetch", default="2", help="comma list of prefetch_factor (workers > 0)")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)

    base = PairedDataModule(args.data, None, batch_size=args.batch_size, num_workers=0)
    spec = EncoderSpec.for_dataset(base.train_set)
    module = PretrainModule.from_config(PretrainConfig(), spec)
    print(f"data {args.data}: {len(base.train_set)} training rows, {base.train_set.variants}, {spec.describe()}")
    print(f"batch {args.batch_size} pairs, {args.steps} timed steps, torch threads {torch.get_num_threads()}")

    resident = [batch for batch, _ in zip(base.train_dataloader(), range(4))]
    train_pairs_per_second(module, itertools.cycle(resident), 2)  # allocator and thread-pool warm-up
    memory_rate = train_pairs_per_second(module, itertools.cycle(resident), args.steps)
    print(f"(b) in-memory tensors: {memory_rate:8.1f} pairs/s")

    settings = [(0, None)] + [
        (workers, prefetch) for workers in map(int, args.workers.split(",")) if workers > 0
        for prefetch in map(int, args.prefetch.split(","))
    ]
    if 0 not in map(int, args.workers.split(",")):
        settings = settings[1:]
    reaching = []
    for workers, prefetch in settings:
        data = PairedDataModule(args.data, None, batch_size=args.batch_size, num_workers=workers,
                                prefetch_factor=prefetch)
        label = f"num_workers={workers}" + (f", prefetch_factor={prefetch}" if prefetch else "")
        loader_rate = loader_pairs_per_second(forever(data.train_dataloader()), args.steps)
        hdf5_rate = train_pairs_per_second(module, forever(data.train_dataloader()), args.steps)
        ratio = hdf5_rate / memory_rate
        print(f"(a) HDF5 DataModule {label:34s} {hdf5_rate:8.1f} pairs/s   a/b = {ratio:.3f}   "
              f"(c) loader alone {loader_rate:8.1f} pairs/s = {loader_rate / memory_rate:5.1f}x training")
        if ratio >= 0.9:
            reaching.append(label)
    memory_after = train_pairs_per_second(module, itertools.cycle(resident), args.steps)
    print(f"(b) in-memory tensors again: {memory_after:8.1f} pairs/s (drift {memory_after / memory_rate - 1:+.1%})")
    print("reach a/b >= 0.9: " + ("; ".join(reaching) if reaching else "none"))


if __name__ == "__main__":
    main()
