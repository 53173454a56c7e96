"""The verified row index beside a dataset's manifest: used while no shard changed, rebuilt when one did or when
the index does not verify, written only where crl's marker is."""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest

from crl.data import reader
from crl.data.reader import LOW_DIMENSIONAL, read_index
from crl.data.row_index import INDEX_NAME
from crl.files import OUTPUTS_MARKER, read_outputs_marker


@pytest.fixture
def dataset(smoke_dataset, tmp_path):
    copy = tmp_path / "paired"
    shutil.copytree(smoke_dataset, copy)
    (copy / INDEX_NAME).unlink(missing_ok=True)  # as collect left it: no index yet
    return copy


def fields(index) -> dict[str, np.ndarray]:
    return {**index.fields, "file_of_row": index.file_of_row, "row_in_file": index.row_in_file}


def same(a, b) -> bool:
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


def reading_shards(monkeypatch) -> list[int]:
    """Counts reads of the shards' rows (the index's absence)."""
    calls, read_rows = [], reader._read_rows
    monkeypatch.setattr(reader, "_read_rows", lambda dataset: calls.append(1) or read_rows(dataset))
    return calls


def test_the_first_read_writes_the_index_and_the_next_reads_no_shard(dataset, monkeypatch):
    calls = reading_shards(monkeypatch)
    first = read_index(dataset)
    assert (dataset / INDEX_NAME).is_file() and INDEX_NAME in read_outputs_marker(dataset)["files"]
    second = read_index(dataset)
    assert len(calls) == 1 and same(fields(first), fields(second))
    assert set(fields(second)) == {*LOW_DIMENSIONAL, "file_of_row", "row_in_file"}


@pytest.mark.parametrize("change", ["a shard rewritten", "the index edited"])
def test_a_changed_shard_or_an_index_that_does_not_verify_is_read_again(dataset, monkeypatch, change):
    truth = fields(read_index(dataset))
    if change == "a shard rewritten":
        shard = sorted((dataset / "shards").glob("*.h5"))[0]
        stat = shard.stat()
        os.utime(shard, ns=(stat.st_atime_ns, stat.st_mtime_ns + 1_000_000))  # same bytes, written again
    else:  # a valid npz whose numbers differ from the shards': its sidecar tells
        index = dataset / INDEX_NAME
        with np.load(index) as stored:
            arrays = {name: stored[name] for name in stored.files}
        arrays["reward"] = arrays["reward"] + 1.0
        with open(index, "wb") as handle:
            np.savez(handle, **arrays)
    calls = reading_shards(monkeypatch)
    again = read_index(dataset)
    assert len(calls) == 1 and same(fields(again), truth)
    assert same(fields(read_index(dataset)), truth) and len(calls) == 1  # the rewritten index serves the next read


def test_no_index_is_written_where_the_folder_is_not_crls(dataset):
    truth = fields(read_index(dataset))
    (dataset / INDEX_NAME).unlink()
    (dataset / OUTPUTS_MARKER).unlink()  # shards copied without crl's listing: nothing there is crl's to write
    assert same(fields(read_index(dataset)), truth) and not (dataset / INDEX_NAME).exists()


def test_a_folder_that_refuses_the_write_is_still_read(dataset, monkeypatch):
    """A shared, read-only dataset (or a full disk): the rows come from the shards, nothing is said or left."""
    from crl.data import row_index

    def refused(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(row_index, "atomic_write", refused)
    index = read_index(dataset)
    assert len(index.fields["episode"]) > 0 and not (dataset / INDEX_NAME).exists()
