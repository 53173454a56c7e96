"""``PairedDepthDataset``: paired depth stacks and the low-dimensional fields, for torch.

The small per-row fields are read into memory once; depth is read lazily from HDF5 handles that
each DataLoader worker opens for itself (h5py handles do not survive fork or pickling), at most
``MAX_OPEN_FILES`` at a time: a dataset of thousands of shards stays under the open-file limit, and
the chunk caches (``crl.data.shard.CHUNK_CACHE_BYTES`` each) stay bounded.
"""

from __future__ import annotations

import os
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
import torch

from crl.config import CollectConfig, SimConfig, from_dict
from crl.data import schema
from crl.data.card import dataset_folder
from crl.data.manifest import DatasetFiles, layout_of, open_dataset, unlisted_shard_problem
from crl.data.row_index import load_row_index, save_row_index
from crl.data.shard import open_h5
from crl.errors import UserError, check_choice
from crl.files import OutputFolder

LOW_DIMENSIONAL = ("velocity", "goal", "action", "reward", "d_min", "episode", "agent", "step")
SPLITS = ("train", "val", "all")
MAX_OPEN_FILES = 32
"""Depth handles kept open per process, least recently used closed first."""


def split_episodes(episodes: np.ndarray, split: str, val_fraction: float, seed: int) -> np.ndarray:
    """The episodes of a split: a seeded shuffle, the first ``val_fraction`` of it is validation.

    Validation gets at least one episode whenever there are two or more and ``val_fraction > 0``.
    """
    check_choice("split", split, SPLITS)
    if not 0.0 <= val_fraction < 1.0:
        raise UserError(f"val_fraction {val_fraction} is outside [0, 1)")
    if split == "all":
        return np.sort(episodes)
    shuffled = np.random.default_rng(seed).permutation(np.sort(episodes))
    val_count = int(round(val_fraction * len(shuffled)))
    if val_fraction > 0 and len(shuffled) >= 2:
        val_count = max(1, val_count)
    chosen = shuffled[:val_count] if split == "val" else shuffled[val_count:]
    return np.sort(chosen)


@dataclass(frozen=True)
class DatasetIndex:
    """What every split of a dataset shares, read once: its files and the small per-row fields of all of them."""

    dataset: DatasetFiles
    fields: dict[str, np.ndarray]
    file_of_row: np.ndarray
    row_in_file: np.ndarray


def read_index(path: str | Path) -> DatasetIndex:
    """Open the dataset and read every file's small fields (each file's metadata and episode table verified on
    the way: ``open_h5``); the train and validation splits of one dataset share it instead of reading it twice.
    A folder's verified row index (``crl.data.row_index``) stands in for the read while no shard has changed."""
    dataset = open_dataset(path)
    folder = None if dataset.packed else _crl_dataset_folder(Path(path))
    if folder is not None:
        stored = load_row_index(folder.path, dataset.manifest, dataset.files, folder.owned)
        if stored is not None:
            return DatasetIndex(dataset, {name: stored[name] for name in LOW_DIMENSIONAL}, stored["file_of_row"],
                                stored["row_in_file"])
    index = _read_rows(dataset)
    if folder is not None:
        save_row_index(folder.path, dataset.manifest, dataset.files,
                       {**index.fields, "file_of_row": index.file_of_row, "row_in_file": index.row_in_file},
                       folder.claim)
    return index


def _crl_dataset_folder(folder: Path) -> OutputFolder | None:
    """The folder's listing where crl's dataset marker is there (the only folders the row index is kept in)."""
    try:
        listing = dataset_folder(folder)
    except UserError:  # a marker of another kind of output
        return None
    return listing if listing.marked else None


def _read_rows(dataset: DatasetFiles) -> DatasetIndex:
    parts: dict[str, list[np.ndarray]] = {name: [] for name in LOW_DIMENSIONAL}
    file_of_row, row_in_file = [], []
    entries = [None] if dataset.packed else dataset.manifest["shards"]
    for index, (file, entry) in enumerate(zip(dataset.files, entries)):
        with open_h5(file) as handle:
            for name in LOW_DIMENSIONAL:
                parts[name].append(handle[name][:])
            rows = handle["episode"].shape[0]
            problem = unlisted_shard_problem(handle.attrs, parts["episode"][-1], dataset.manifest, entry)
        if problem is not None:
            raise UserError(f"{str(file)!r} {problem}: it is not the dataset's own shard; crl data check "
                            f"{str(file.parent.parent)!r} names every problem")
        file_of_row.append(np.full(rows, index, dtype=np.int32))
        row_in_file.append(np.arange(rows, dtype=np.int64))
    fields = {name: np.concatenate(values) for name, values in parts.items()}
    return DatasetIndex(dataset, fields, np.concatenate(file_of_row), np.concatenate(row_in_file))


class PairedDepthDataset(torch.utils.data.Dataset):
    """Items are dicts: ``depth`` float32 [variants, stack, H, W] in metres, plus ``velocity``,
    ``goal``, ``action`` [3], ``reward``, ``d_min`` [variants] and ``episode``, ``agent``, ``step``.

    ``path`` is a dataset folder or a packed ``.h5``. ``variants`` picks and orders variants by name
    (default: all, in stored order). Splits are by episode, never by row.
    """

    def __init__(self, path: str | Path, stack: int = 4, variants: list[str] | None = None,
                 split: str = "train", val_fraction: float = 0.1, seed: int = 0, index: DatasetIndex | None = None):
        """``index``: the dataset's ``read_index``, where several splits of it are opened at once."""
        index = index or read_index(path)
        dataset = index.dataset
        self.path = Path(path)
        self.manifest = dataset.manifest
        self.files = dataset.files
        self.stack = int(stack)
        if self.stack < 1:
            raise UserError(f"stack {stack} is not valid; need a frame count >= 1")
        stored = list(self.manifest["variants"])
        self.variants = list(variants) if variants else stored
        for name in self.variants:
            check_choice("variant for this dataset", name, stored)
        self._variant_index = np.array([stored.index(name) for name in self.variants])
        self.image_size = int(self.manifest["image_size"])
        self.layout = layout_of(self.manifest)
        self.config: CollectConfig = from_dict(CollectConfig, self.manifest["config"])
        self.sim_config: SimConfig = self.config.sim

        fields = index.fields
        keep = np.isin(fields["episode"], split_episodes(np.unique(fields["episode"]), split, val_fraction, seed))
        self._fields = {name: values[keep] for name, values in fields.items()}
        self._file_of_row = index.file_of_row[keep]
        self._row_in_file = index.row_in_file[keep]
        self._handles: OrderedDict[int, h5py.File] = OrderedDict()
        self._pid = None

    @property
    def episodes(self) -> np.ndarray:
        return np.unique(self._fields["episode"])

    def __len__(self) -> int:
        return len(self._row_in_file)

    def _handle(self, index: int) -> h5py.File:
        if self._pid != os.getpid():  # a fresh process (DataLoader worker): inherited handles are unusable
            self._handles, self._pid = OrderedDict(), os.getpid()
        if index in self._handles:
            self._handles.move_to_end(index)
            return self._handles[index]
        if len(self._handles) >= MAX_OPEN_FILES:
            self._handles.popitem(last=False)[1].close()
        # Its episode table was verified when the index was read (read_index).
        self._handles[index] = open_h5(self.files[index], verify=False)
        return self._handles[index]

    def depth_stack(self, item: int) -> np.ndarray:
        """float32 [variants, stack, H, W] metres for dataset item ``item``."""
        return self._depth_stacks([item])[0]

    def _depth_stacks(self, items: list[int]) -> list[np.ndarray]:
        """Depth stacks of ``items``; the items of one file that lie close together share one contiguous read, so
        a batch of neighbouring rows (``blocks``) decompresses each chunk once instead of once per stack it serves,
        and each row is converted to metres once."""
        if not len(items):
            return []
        rows, steps, files = self._row_in_file[items], self._fields["step"][items], self._file_of_row[items]
        starts = rows - np.minimum(steps, self.stack - 1)  # the oldest frame of each stack
        order = np.lexsort((rows, files))
        gap = schema.rows_per_chunk(self.layout)  # rows between two stacks worth reading through: in shared chunks
        stacks: list[np.ndarray | None] = [None] * len(items)
        group = [order[0]]
        for position in list(order[1:]) + [None]:
            if position is not None and files[position] == files[group[-1]] and \
                    starts[position] <= rows[group[-1]] + gap:
                group.append(position)
                continue
            first, last = int(starts[group].min()), int(rows[group].max())
            frames = self._handle(int(files[group[0]]))["depth"][first:last + 1]  # one contiguous read
            frames = schema.millimetres_to_metres(frames[:, self._variant_index])  # each row converted once
            for member in group:
                picked = frames[schema.stack_rows(int(rows[member]), int(steps[member]), self.stack) - first]
                stacks[member] = picked.transpose(1, 0, 2, 3)
            group = [position]
        return stacks

    def blocks(self, block_rows: int) -> np.ndarray:
        """First item of each block: runs of up to ``block_rows`` items that are consecutive rows of one file, the
        unit a chunk-aware shuffle (``crl.pretrain.datamodule.BlockShuffle``) keeps together."""
        if block_rows < 1:
            raise UserError(f"block_rows {block_rows} is not valid; need >= 1")
        if not len(self):
            return np.zeros(0, dtype=np.int64)
        run_start = np.r_[True, (np.diff(self._file_of_row) != 0) | (np.diff(self._row_in_file) != 1)]
        first_of_run = np.maximum.accumulate(np.where(run_start, np.arange(len(self)), 0))
        return np.flatnonzero((np.arange(len(self)) - first_of_run) % block_rows == 0)

    def __getitem__(self, item: int) -> dict[str, torch.Tensor]:
        return self.__getitems__([item])[0]

    def __getitems__(self, items: list[int]) -> list[dict[str, torch.Tensor]]:
        """The samples of ``items`` (the DataLoader's batched fetch: one call per batch)."""
        for item in items:
            if not -len(self) <= item < len(self):
                raise IndexError(item)
        items = [item % len(self) for item in items]
        if not items:
            return []
        # Each field read for the whole batch at once, then one view per sample: Python costs per item add up at
        # thousands of stacks/s.
        batch = {"depth": torch.from_numpy(np.stack(self._depth_stacks(items)))}
        for name, values in self._fields.items():
            values = values[items]
            batch[name] = torch.from_numpy(values[:, self._variant_index] if name == "d_min" else values)
        return [{name: values[k] for name, values in batch.items()} for k in range(len(items))]

    def __getstate__(self):
        state = dict(self.__dict__)
        state["_handles"], state["_pid"] = OrderedDict(), None
        return state

    def close(self) -> None:
        for handle in self._handles.values():
            handle.close()
        self._handles = OrderedDict()
