"""The LightningDataModule: a paired dataset (folder or packed file) split by episode."""

from __future__ import annotations

import lightning.pytorch as pl
import numpy as np
import torch
from torch.utils.data import DataLoader

from crl.data import PairedDepthDataset
from crl.data.reader import read_index
from crl.errors import UserError


class EpochShuffle(torch.utils.data.Sampler):
    """A permutation per epoch seeded from (seed, epoch) alone, so a run resumed at epoch k draws the
    batches an uninterrupted one would (one generator carried across epochs restarts on resume).
    Lightning calls ``set_epoch`` before each epoch."""

    def __init__(self, size: int, seed: int):
        self.size, self.seed, self.epoch = size, seed, 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return self.size

    def __iter__(self):
        seed = int(np.random.SeedSequence([self.seed, self.epoch]).generate_state(1)[0])
        return iter(torch.randperm(self.size, generator=torch.Generator().manual_seed(seed)).tolist())


class BlockShuffle(EpochShuffle):
    """Chunk-aware shuffle (WebDataset's shard + buffer shuffle, FFCV's quasi-random order): the blocks of
    consecutive rows (``PairedDepthDataset.blocks``) in a seeded random order, then the items within each window
    of ``buffer`` items of that stream permuted. With ``buffer`` = the batch size every batch is one window, so
    the reader (``__getitems__``) reads each block of a batch in one contiguous read: a depth chunk is
    decompressed about once per epoch instead of once per stack it serves. Every item once per epoch, the
    order from (seed, epoch) alone, whatever the DataLoader's workers."""

    def __init__(self, block_starts: np.ndarray, size: int, buffer: int, seed: int):
        super().__init__(size, seed)
        self.block_starts, self.buffer = np.asarray(block_starts, dtype=np.int64), int(buffer)

    def __iter__(self):
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, self.epoch]))
        starts = self.block_starts
        lengths = np.diff(np.r_[starts, self.size])
        order = rng.permutation(len(starts))
        # Items of the blocks in their shuffled order: each block's start repeated over its length, plus 0, 1, ...
        lengths_in_order = lengths[order]
        offsets = np.arange(self.size) - np.repeat(np.cumsum(lengths_in_order) - lengths_in_order, lengths_in_order)
        items = np.repeat(starts[order], lengths_in_order) + offsets
        for start in range(0, self.size, self.buffer):
            items[start:start + self.buffer] = rng.permutation(items[start:start + self.buffer])
        return iter(items.tolist())


class PairedDataModule(pl.LightningDataModule):
    """Train and validation loaders over ``PairedDepthDataset``; validation holds whole episodes.

    Training batches drop the ragged last batch: the CRL terms standardise over the batch, and
    a batch of one or two pairs has no meaningful per-dimension statistics.
    """

    def __init__(
        self, path: str, stack: int | None, variants: list[str] | None = None, batch_size: int = 128,
        num_workers: int = 2, val_fraction: float = 0.1, seed: int = 0, pin_memory: bool = False,
        prefetch_factor: int | None = None, persistent_workers: bool = True, shuffle_block_rows: int = 1,
    ):
        """``shuffle_block_rows`` 1: a full shuffle of the training items (``EpochShuffle``); more: the chunk-aware
        ``BlockShuffle`` over blocks of that many consecutive rows, one batch per shuffle buffer."""
        super().__init__()
        if shuffle_block_rows < 1:
            raise UserError(f"shuffle_block_rows {shuffle_block_rows} is not valid; need >= 1 (1: a full shuffle)")
        # Opening is cheap (manifest + small fields); do it now so bad paths fail before training.
        index = read_index(path)  # both splits share one read of the files' small fields
        if stack is None:
            stack = int(index.dataset.manifest["config"]["sim"]["stack"])
        self.path, self.stack, self.variants = path, stack, variants
        self.batch_size, self.num_workers = batch_size, num_workers
        self.val_fraction, self.seed = val_fraction, seed
        self.pin_memory, self.prefetch_factor = pin_memory, prefetch_factor
        self.persistent_workers = persistent_workers
        self.shuffle_block_rows = shuffle_block_rows
        self.train_set = PairedDepthDataset(path, stack, variants, "train", val_fraction, seed, index)
        self.val_set = PairedDepthDataset(path, stack, variants, "val", val_fraction, seed, index)
        if len(self.train_set) < batch_size:
            raise UserError(
                f"batch size {batch_size} is larger than the {len(self.train_set)} training rows of "
                f"{str(path)!r}; use --batch-size {max(2, len(self.train_set))} or less, or collect more episodes"
            )

    @property
    def has_validation(self) -> bool:
        return len(self.val_set) > 0

    def train_sampler(self) -> EpochShuffle:
        if self.shuffle_block_rows == 1:
            return EpochShuffle(len(self.train_set), self.seed)
        return BlockShuffle(self.train_set.blocks(self.shuffle_block_rows), len(self.train_set), self.batch_size,
                            self.seed)

    def _loader(self, dataset, sampler: EpochShuffle | None, drop_last: bool) -> DataLoader:
        workers = self.num_workers
        options = {}
        if workers > 0:
            options["persistent_workers"] = self.persistent_workers
            if self.prefetch_factor is not None:
                options["prefetch_factor"] = self.prefetch_factor
        return DataLoader(
            dataset, batch_size=self.batch_size, sampler=sampler,
            drop_last=drop_last, num_workers=workers, pin_memory=self.pin_memory, **options,
        )

    def train_dataloader(self) -> DataLoader:
        return self._loader(self.train_set, self.train_sampler(), drop_last=True)

    def val_dataloader(self) -> DataLoader:
        return self._loader(self.val_set, None, drop_last=len(self.val_set) >= self.batch_size)
