"""Write one shard: episodes appended in order to a temporary file that is renamed when complete.

A file under its final name is therefore always whole; an interrupted write leaves only a
``*.tmp-*`` file, which the next run deletes. The bytes depend only on what is appended (h5py
stores no timestamps), so the same episodes give the same file and the same sha256.

A shard is built in memory and written to disk in one go by Python: HDF5 failing a write on a
full disk leaves its file in a state that no close can recover (dozens of tracebacks, then a
segfault), while a failed Python write is one ``OSError`` with its errno.
"""

from __future__ import annotations

import errno
import hashlib
import io
import json
import os
import re
import uuid
from pathlib import Path

import h5py
import numpy as np

import crl
from crl.checksums import sha256_of  # noqa: F401  (re-exported: shards are hashed with it)
from crl.data import schema

TEMP_MARK = ".tmp-"
CHUNK_CACHE_BYTES = 4 * 1024 * 1024
"""Per open file: many whole depth chunks, so consecutive stacks decompress each chunk once."""


class ShardWriter:
    """Append whole episodes (rows + one episode-table entry each), then ``close()`` to publish."""

    def __init__(self, path: str | Path, layout: schema.Layout, compression: str, attrs: dict,
                 in_memory: bool = True, version: int = schema.FORMAT_VERSION, content_digest: bool = False):
        """``version`` below the current one only to repack an older dataset in its own layout;
        ``content_digest``: store ``content_sha256`` before the rename (packed files, which no manifest lists)."""
        self.path = Path(path)
        self.layout = layout
        self.version = version
        self.content_digest = content_digest
        self._final_rows = 0
        # A unique temporary name: two attempts at the same shard (Ray retries) never share a file.
        self.temp_path = self.path.with_name(f"{self.path.name}{TEMP_MARK}{uuid.uuid4().hex[:12]}")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._rows = 0
        self._episodes: list[dict] = []
        self._file = None
        self._memory = io.BytesIO() if in_memory else None
        # Ctrl-C can land anywhere: whatever stops the writer early deletes its temporary file.
        try:
            self._file = h5py.File(self._memory if in_memory else self.temp_path, "w")
            self._create_row_datasets(compression)
            for key, value in {**attrs, schema.ATTR_FORMAT: schema.FORMAT_NAME,
                               schema.ATTR_VERSION: version,
                               schema.ATTR_VARIANTS: list(layout.variants),
                               schema.ATTR_COMPRESSION: compression,
                               schema.ATTR_CRL_VERSION: crl.__version__}.items():
                self._file.attrs[key] = value
        except BaseException:
            self.abort()
            raise

    def _create_row_datasets(self, compression: str) -> None:
        options = schema.dataset_options(compression)
        depth_chunk = schema.rows_per_chunk(self.layout)
        for group, fields in schema.groups(self.version):
            if group == schema.EPISODES_GROUP:  # written whole on close
                continue
            parent = self._file.require_group(group) if group else self._file
            for field in fields:
                row_shape = field.shape(self.layout)
                # Small per-row fields are cheap; chunk them in long runs so they read in one go.
                chunk_rows = depth_chunk if field.name == "depth" else 4096
                dataset = parent.create_dataset(
                    field.name, shape=(0, *row_shape), maxshape=(None, *row_shape), dtype=field.dtype,
                    chunks=(chunk_rows, *row_shape), **options,
                )
                describe(dataset, field)

    def append_episode(self, rows: dict[str, np.ndarray], episode: dict, final: dict | None = None) -> None:
        """``rows``: every row field, already ordered by (agent, step); ``episode``: its table entry;
        ``final``: per UAV in agent order, ``schema.FINAL_OBSERVATION`` after its last row (version 2)."""
        count = len(rows["episode"])
        _append(self._file, schema.ROW_FIELDS, rows, self._rows, self.layout)
        if schema.has_final(self.version):
            if final is None:
                raise ValueError(f"a version {self.version} shard needs every UAV's final observation")
            agent = np.asarray(rows["agent"])
            last = np.flatnonzero(np.r_[agent[1:] != agent[:-1], True])  # each UAV's last row
            entries = {**final, "episode": np.asarray(rows["episode"])[last], "agent": agent[last],
                       "row": self._rows + last}
            _append(self._file[schema.FINAL_GROUP], schema.FINAL_FIELDS, entries, self._final_rows, self.layout)
            self._final_rows += len(last)
        self._episodes.append({**episode, "row_start": self._rows, "row_count": count})
        self._rows += count

    @property
    def rows(self) -> int:
        return self._rows

    def close(self) -> None:
        """Write the episode table, flush to disk and rename to the final name."""
        try:
            group = self._file.create_group(schema.EPISODES_GROUP)
            for field in schema.EPISODE_FIELDS:
                shape = (len(self._episodes), *field.shape(self.layout))
                values = [e[field.name] for e in self._episodes]
                values = (schema.text_array(values) if field.dtype == schema.TEXT
                          else np.array(values, dtype=field.dtype)).reshape(shape)
                # Fletcher-32, as every row array: HDF5 then checks the table on every read (verify_episode_table).
                describe(group.create_dataset(field.name, data=values, fletcher32=True), field)
            self._file.attrs[schema.ATTR_ROWS] = self._rows
            self._file.attrs[schema.ATTR_EPISODE_COUNT] = len(self._episodes)
            if self.content_digest:  # before the rename: a file under its final name always carries it
                self._file.attrs[schema.ATTR_CONTENT_SHA256] = content_sha256(self._file)
            self._file.close()
            if self._memory is not None:
                with open(self.temp_path, "wb") as handle:
                    handle.write(self._memory.getbuffer())
                    handle.flush()
                    os.fsync(handle.fileno())
                self._memory = None
            else:
                with open(self.temp_path, "rb") as handle:
                    os.fsync(handle.fileno())
            os.replace(self.temp_path, self.path)
        except BaseException:
            self.abort()
            raise

    def abort(self) -> None:
        """Drop the temporary file (the final name is never touched)."""
        if self._file is not None and self._file.id.valid:
            try:
                self._file.close()
            except Exception:  # a half-written file may not close cleanly; it is deleted either way
                pass
        self.temp_path.unlink(missing_ok=True)

    def __enter__(self) -> ShardWriter:
        return self

    def __exit__(self, exc_type, exc, traceback) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def _append(parent, fields, values_by_name: dict, start: int, layout: schema.Layout) -> None:
    count = len(values_by_name[fields[0].name])
    for field in fields:
        values = np.asarray(values_by_name[field.name], dtype=field.dtype)
        expected = (count, *field.shape(layout))
        if values.shape != expected:
            raise ValueError(f"field {field.name}: shape {values.shape}, expected {expected}")
        dataset = parent[field.name]
        dataset.resize(start + count, axis=0)
        dataset[start:] = values


def describe(dataset, field: schema.Field) -> None:
    """The field's unit and meaning on the array itself, for readers without crl."""
    dataset.attrs[schema.ATTR_UNIT] = field.unit
    dataset.attrs[schema.ATTR_DESCRIPTION] = field.description


def content_sha256(handle: h5py.File, block_rows: int = 1024) -> str:
    """sha256 of a file's array values, whatever their chunking and compression: per array (every group of
    its version) the digest of its C-order bytes, read in row blocks; then one digest over those."""
    version = int(handle.attrs.get(schema.ATTR_VERSION, 1))
    lines = []
    for group, fields in schema.groups(version):
        for field in fields:
            name = schema.label(group, field.name)
            dataset, digest = handle[name], hashlib.sha256()
            for start in range(0, dataset.shape[0], block_rows):
                digest.update(np.ascontiguousarray(dataset[start:start + block_rows]).tobytes())
            lines.append(f"{name}:{digest.hexdigest()}\n")
    return hashlib.sha256("".join(sorted(lines)).encode()).hexdigest()


def open_h5(path: str | Path, verify: bool = True) -> h5py.File:
    """Open a shard for reading with a chunk cache that holds several stacks' chunks; its metadata and episode
    table are verified first (``verify_metadata``, ``verify_episode_table``), so no reader acts on a damaged
    layout, seed or row count.
    ``verify=False`` only to reopen a file whose table this reader verified already (it costs a read of
    every table array, more than the open itself)."""
    try:
        import hdf5plugin  # noqa: F401  registers Blosc/Zstd for datasets written with it
    except ImportError:
        pass
    handle = h5py.File(path, "r", rdcc_nbytes=CHUNK_CACHE_BYTES, rdcc_nslots=10007)
    if not verify:
        return handle
    try:
        verify_metadata(handle, path)
        verify_episode_table(handle, path)
    except BaseException:
        handle.close()
        raise
    return handle


METADATA_ERRORS = (KeyError, RuntimeError, ValueError, TypeError)
"""What h5py raises (besides OSError) where a file's metadata is damaged: opening an object, iterating a group."""


def verify_metadata(handle: h5py.File, path: str | Path) -> None:
    """Check the metadata HDF5 does not checksum (superblock, object headers, group heaps, chunk indexes): every
    array of the schema is there and opens with its dtype, its shape agrees with its maximum shape and with its
    group's count (the rows or episodes attribute), and its chunk index covers it once with every filter applied. A
    flipped dimension would otherwise read as extra zero rows, a flipped chunk coordinate as zeros, a flipped filter
    mask as undecoded bytes, a flipped byte-order bit as other numbers and a flipped letter of a name as an array
    that is not there, all silently; a damaged heap as a KeyError or RuntimeError of h5py's. A failure is an
    ``OSError`` (EIO) naming the file."""
    try:
        problem = _metadata_problem(handle)
    except METADATA_ERRORS as error:
        problem = " ".join(str(error).strip("'\"").split()) or type(error).__name__
    if problem is not None:
        raise OSError(errno.EIO, f"its HDF5 metadata is damaged ({problem}); crl data check names every problem",
                      str(path))


def _metadata_problem(handle: h5py.File) -> str | None:
    attrs = handle.attrs
    counts = {"": attrs.get(schema.ATTR_ROWS), schema.EPISODES_GROUP: attrs.get(schema.ATTR_EPISODE_COUNT)}
    for group, fields in schema.groups(int(attrs.get(schema.ATTR_VERSION, 1))):
        expected = None if counts.get(group) is None else int(counts[group])
        for field in fields:
            name = schema.label(group, field.name)
            if name not in handle:  # a flipped letter of its name in a group's heap: it would be read as absent
                return f"{name} is missing"
            dataset = handle[name]  # not handle.get, which calls an object that fails to open missing
            if not isinstance(dataset, h5py.Dataset):
                return f"{name} is not an array"
            expected = dataset.shape[0] if expected is None else expected
            problem = _array_problem(name, dataset, field, expected)
            if problem is not None:
                return problem
        if group in handle:
            list(handle[group].items())  # a damaged group heap fails here, not in a reader
    return None


def _array_problem(name: str, dataset: h5py.Dataset, field: schema.Field, rows: int) -> str | None:
    shape, maximum = dataset.shape, dataset.maxshape
    if dataset.dtype != field.dtype:
        return f"{name} is {dataset.dtype}, not {field.dtype}"
    if shape[0] != rows or shape[1:] != maximum[1:] or maximum[0] not in (None, shape[0]):
        return f"{name} has shape {shape} (at most {maximum}), where its group holds {rows} rows"
    chunks = dataset.chunks  # a property that asks HDF5 each time: read once, not once per chunk
    if chunks is None:
        return None
    found = []
    dataset.id.chunk_iter(lambda chunk: found.append((chunk.chunk_offset, chunk.filter_mask)))
    expected = int(np.prod([-(-extent // size) for extent, size in zip(shape, chunks)]))
    misplaced = [offset for offset, _ in found
                 if any(o % c or o >= extent for o, c, extent in zip(offset, chunks, shape))]
    if len(found) != expected or len({offset for offset, _ in found}) != expected or misplaced:
        return f"the chunk index of {name} does not cover its {shape[0]} rows"
    if any(mask for _, mask in found):
        return f"a chunk of {name} is marked as stored without its filters"
    return None


def verify_episode_table(handle: h5py.File, path: str | Path) -> None:
    """Read every Fletcher-32 array of the episode table, which makes HDF5 check it; a failure is an
    ``OSError`` (EIO) naming the file. A table written before it had Fletcher-32 is read unchecked
    (the manifest's sha256 still covers its bytes)."""
    table = handle.get(schema.EPISODES_GROUP)
    for name, dataset in (table.items() if isinstance(table, h5py.Group) else []):
        if isinstance(dataset, h5py.Dataset) and dataset.fletcher32:
            try:
                dataset[()]
            except OSError:
                raise OSError(errno.EIO, f"its episode table ({name}) fails its Fletcher-32 checksum: the file is "
                              "damaged; crl data check names every problem", str(path)) from None


def shard_name(index: int) -> str:
    return f"shard-{index:05d}.h5"


def is_shard_name(name: str) -> bool:
    """Whether ``name`` is one ``shard_name`` gives."""
    return re.fullmatch(r"shard-\d{5,}\.h5", name) is not None


def read_attrs(path: str | Path) -> dict:
    """The file attributes as plain Python values (JSON config decoded)."""
    with h5py.File(path, "r") as handle:
        attrs = {key: _plain(value) for key, value in handle.attrs.items()}
    for key in (schema.ATTR_CONFIG, schema.ATTR_MANIFEST):
        if key in attrs:
            attrs[key] = json.loads(attrs[key])
    return attrs


def _plain(value):
    if isinstance(value, np.ndarray):
        return [_plain(v) for v in value.tolist()]
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.generic):
        return value.item()
    return value


def iter_episodes(path: str | Path):
    """Yield ``(rows, episode, final)`` per episode of a shard or packed file, as ``append_episode``
    takes them (``final`` is None in a version 1 file)."""
    with open_h5(path) as handle:
        table = {name: handle[schema.EPISODES_GROUP][name][:] for name in schema.EPISODE_FIELD_NAMES}
        final_group = handle.get(schema.FINAL_GROUP)
        final_episode = final_group["episode"][:] if final_group is not None else None
        for index in range(len(table["episode"])):
            start, count = int(table["row_start"][index]), int(table["row_count"][index])
            rows = {name: handle[name][start:start + count] for name in schema.ROW_FIELD_NAMES}
            final = None
            if final_group is not None:  # entries are in row order: each episode's are one sorted run
                episode_id = table["episode"][index]
                span = slice(int(np.searchsorted(final_episode, episode_id, "left")),
                             int(np.searchsorted(final_episode, episode_id, "right")))
                final = {name: final_group[name][span] for name in schema.FINAL_OBSERVATION}
            yield rows, {name: values[index] for name, values in table.items()}, final
