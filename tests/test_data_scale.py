"""A dataset of many small shards opens in time linear in the shard count: counted file opens, array reads and
stats while opening it and building the reader's index (no timing assertion)."""

import os

import h5py
import numpy as np
import pytest
import torch
from test_data_roundtrip import write_synthetic

from crl.data import PairedDepthDataset, open_dataset
from crl.data.reader import MAX_OPEN_FILES

pytestmark = pytest.mark.xdist_group("test_data_scale")  # its module fixtures are built once, on one worker

SHARD_COUNTS = (40, 80, 160)
"""Each train split (90 % of the shards) holds more files than the reader keeps open (``MAX_OPEN_FILES``)."""


@pytest.fixture(scope="module")
def many_shards(tmp_path_factory):
    """A folder of one-episode shards (2 UAVs of 2 and 1 steps each) for each of ``SHARD_COUNTS``."""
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
    assert 0.9 * min(SHARD_COUNTS) > MAX_OPEN_FILES  # every size evicts open files, the smallest too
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


@pytest.fixture(scope="module")
def episodes_of_varied_length(tmp_path_factory):
    """A dataset of 12 episodes in 4 shards, UAV flights of 1 to 12 steps (so blocks are cut short by files)."""
    folder = tmp_path_factory.mktemp("varied") / "paired"
    lengths = {e: (1 + e % 5, 12 - e % 7) for e in range(12)}
    write_synthetic(folder, lengths=lengths, shards=((0, 1, 2), (3, 4, 5), (6, 7, 8), (9, 10, 11)))
    return folder


@pytest.fixture(scope="module")
def varied_rows(episodes_of_varied_length):
    """Every row of ``episodes_of_varied_length`` as written (the same seeded draws again)."""
    lengths = {e: (1 + e % 5, 12 - e % 7) for e in range(12)}
    return write_synthetic(episodes_of_varied_length.parent / "again", lengths=lengths,
                           shards=((0, 1, 2), (3, 4, 5), (6, 7, 8), (9, 10, 11)))


def keys(batch) -> list[tuple[int, int, int]]:
    return list(zip(batch["episode"].tolist(), batch["agent"].tolist(), batch["step"].tolist()))


def epoch_order(data, epoch: int) -> list[int]:
    sampler = data.train_sampler()
    sampler.set_epoch(epoch)
    return list(sampler)


@pytest.mark.parametrize("block_rows", [1, 4])
def test_shuffles_cover_every_item_of_the_split_once_per_epoch(episodes_of_varied_length, block_rows):
    from crl.pretrain.datamodule import PairedDataModule

    data = PairedDataModule(str(episodes_of_varied_length), 2, batch_size=8, num_workers=0, val_fraction=0.25,
                            shuffle_block_rows=block_rows)
    for epoch in (0, 1):
        order = epoch_order(data, epoch)
        assert sorted(order) == list(range(len(data.train_set))), "each training item exactly once"
    assert epoch_order(data, 0) != epoch_order(data, 1)
    again = PairedDataModule(str(episodes_of_varied_length), 2, batch_size=8, num_workers=0, val_fraction=0.25,
                             shuffle_block_rows=block_rows)
    assert epoch_order(again, 1) == epoch_order(data, 1), "the order follows from (seed, epoch) alone"
    other = PairedDataModule(str(episodes_of_varied_length), 2, batch_size=8, num_workers=0, val_fraction=0.25,
                             seed=1, shuffle_block_rows=block_rows)
    assert epoch_order(other, 0) != epoch_order(data, 0)
    assert not set(data.train_set.episodes) & set(data.val_set.episodes), "the split is still by episode"


def test_block_shuffle_keeps_blocks_of_consecutive_rows_in_one_batch(episodes_of_varied_length):
    from crl.pretrain.datamodule import PairedDataModule

    data = PairedDataModule(str(episodes_of_varied_length), 2, batch_size=8, num_workers=0, val_fraction=0.25,
                            shuffle_block_rows=4)
    starts = data.train_set.blocks(4)
    block_of = np.searchsorted(starts, np.arange(len(data.train_set)), side="right") - 1
    order = np.array(epoch_order(data, 0))
    rows, files = data.train_set._row_in_file, data.train_set._file_of_row
    lengths = np.diff(np.r_[starts, len(data.train_set)])
    assert lengths.max() == 4 and lengths.min() >= 1
    for start, length in zip(starts, lengths):  # a block is consecutive rows of one file
        assert len(set(files[start:start + length])) == 1 and np.all(np.diff(rows[start:start + length]) == 1)
    blocks_per_batch = [len(set(block_of[order[k:k + 8]])) for k in range(0, len(order), 8)]
    # Each batch of 8 is one shuffle buffer: it holds two blocks of 4, more where blocks are cut short by files or
    # split across the batch's edges; a full shuffle gives nearly 8.
    assert np.mean(blocks_per_batch) <= 4, blocks_per_batch


@pytest.mark.parametrize("block_rows", [1, 4])
def test_shuffled_batches_do_not_depend_on_dataloader_workers(episodes_of_varied_length, block_rows):
    from crl.pretrain.datamodule import PairedDataModule

    def epoch(workers):
        data = PairedDataModule(str(episodes_of_varied_length), 2, batch_size=8, num_workers=workers,
                                val_fraction=0.25, persistent_workers=False, shuffle_block_rows=block_rows)
        return [(keys(batch), batch["depth"]) for batch in data.train_dataloader()]

    serial, parallel = epoch(0), epoch(2)
    assert [k for k, _ in serial] == [k for k, _ in parallel]
    for (_, one), (_, other) in zip(serial, parallel, strict=True):
        assert torch.equal(one, other)


def test_batched_reads_give_each_item_its_own_stack(episodes_of_varied_length, varied_rows):
    dataset = PairedDepthDataset(episodes_of_varied_length, stack=4, split="all")
    items = [5, 3, 4, len(dataset) - 1, 0, 40, 41, 39, 6]  # unordered, neighbours and far apart, across files
    frames = varied_rows["depth"] / np.float32(1000)  # [rows, V, H, W]; item k of split "all" is row k
    for item, sample in zip(items, dataset.__getitems__(items), strict=True):
        rows = item - np.minimum(np.arange(3, -1, -1), varied_rows["step"][item])
        np.testing.assert_array_equal(sample["depth"].numpy(), frames[rows].transpose(1, 0, 2, 3))
        for name in ("episode", "agent", "step", "reward"):
            assert sample[name].item() == pytest.approx(varied_rows[name][item]), name
        one = dataset[item]
        for name in one:
            assert one[name].dtype == sample[name].dtype and torch.equal(one[name], sample[name]), name
    assert dataset.__getitems__([]) == []


def test_the_pretraining_splits_read_each_shard_once(many_shards, monkeypatch):
    """The train and validation sets of PairedDataModule share one index: each shard is opened and verified
    once for both (they were read once per split, which doubled the first-batch latency of a large dataset)."""
    from crl.pretrain.datamodule import PairedDataModule

    count = min(SHARD_COUNTS)
    with monkeypatch.context() as patch:
        counts = Counts(patch)
        data = PairedDataModule(str(many_shards[count]), 1, batch_size=2, num_workers=0, val_fraction=0.2)
        opens = counts.h5_opens
    assert len(data.train_set) and len(data.val_set)
    assert opens == count, (opens, count)
