"""A dataset of many small shards opens in time linear in the shard count: counted file opens, array reads and
stats while opening it and building the reader's index (no timing assertion)."""

import os

import h5py
import numpy as np
import pytest

from crl.data import PairedDepthDataset, open_dataset
from crl.data.reader import MAX_OPEN_FILES
from test_data_roundtrip import write_synthetic

SHARD_COUNTS = (50, 100, 200)


@pytest.fixture(scope="module")
def many_shards(tmp_path_factory):
    """Folders of 50, 100 and 200 one-episode shards (2 UAVs of 2 and 1 steps each)."""
    folders = {}
    for count in SHARD_COUNTS:
        folder = tmp_path_factory.mktemp(f"shards{count}") / "paired"
        write_synthetic(folder, lengths={e: (2, 1) for e in range(count)}, shards=tuple((e,) for e in range(count)))
        folders[count] = folder
    return folders


class Counts:
    """File opens (HDF5 files and plain files), HDF5 array reads and stat calls made while counting."""

    def __init__(self, monkeypatch):
        self.h5_opens = self.array_reads = self.file_opens = self.stats = 0
        counts = self

        class CountingFile(h5py.File):
            def __init__(self, *args, **kwargs):
                counts.h5_opens += 1
                super().__init__(*args, **kwargs)

        read, stat, open_file = h5py.Dataset.__getitem__, os.stat, open

        def counting_read(dataset, key):
            counts.array_reads += 1
            return read(dataset, key)

        def counting_stat(*args, **kwargs):
            counts.stats += 1
            return stat(*args, **kwargs)

        def counting_open(*args, **kwargs):
            counts.file_opens += 1
            return open_file(*args, **kwargs)

        monkeypatch.setattr(h5py, "File", CountingFile)
        monkeypatch.setattr(h5py.Dataset, "__getitem__", counting_read)
        monkeypatch.setattr(os, "stat", counting_stat)
        monkeypatch.setattr("builtins.open", counting_open)
        monkeypatch.setattr("io.open", counting_open)

    def totals(self) -> dict[str, int]:
        return {"h5_opens": self.h5_opens, "array_reads": self.array_reads, "file_opens": self.file_opens,
                "stats": self.stats}


def counted_open(folder, monkeypatch) -> dict[str, int]:
    """Counts of opening ``folder``, building a train split's index and reading one item of every shard."""
    with monkeypatch.context() as patch:
        counts = Counts(patch)
        open_dataset(folder)
        dataset = PairedDepthDataset(folder, stack=2, split="train", val_fraction=0.1, seed=0)
        first_of_file = np.flatnonzero(np.r_[True, np.diff(dataset._file_of_row) != 0])
        for item in first_of_file:
            dataset[int(item)]
        assert len(dataset._handles) == min(len(first_of_file), MAX_OPEN_FILES)  # open files stay bounded
        dataset.close()
        return counts.totals()


def test_many_small_shards_open_in_linear_time(many_shards, monkeypatch):
    counted = {count: counted_open(folder, monkeypatch) for count, folder in many_shards.items()}
    small, middle, large = (counted[n] for n in SHARD_COUNTS)
    for name in small:
        # Linear: each doubling of the shard count adds the same work per shard (a fixed cost aside).
        assert large[name] - middle[name] == 2 * (middle[name] - small[name]), (name, counted)
    per_shard = {name: (middle[name] - small[name]) / (SHARD_COUNTS[1] - SHARD_COUNTS[0]) for name in small}
    # The index opens each shard once and reads its small arrays and episode table; the one item read opens
    # it again without reading the table again. The train split holds 90 % of the shards, hence the ranges.
    assert 1.8 <= per_shard["h5_opens"] <= 2, per_shard
    assert per_shard["array_reads"] <= 8 + 15 + 1, per_shard
    assert per_shard["file_opens"] <= 2 and per_shard["stats"] <= 8, per_shard
