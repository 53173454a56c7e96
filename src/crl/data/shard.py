"""Write one shard: episodes appended in order to a temporary file that is renamed when complete.

A file under its final name is therefore always whole; an interrupted write leaves only a
``*.tmp-*`` file, which the next run deletes. The bytes depend only on what is appended (h5py
stores no timestamps), so the same episodes give the same file and the same sha256.

A shard is built in memory and written to disk in one go by Python: HDF5 failing a write on a
full disk leaves its file in a state that no close can recover (dozens of tracebacks, then a
segfault), while a failed Python write is one ``OSError`` with its errno.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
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
                 in_memory: bool = True, content_digest: bool = False):
        self.path = Path(path)
        self.layout = layout
        # A unique temporary name: two attempts at the same shard (Ray retries) never share a file.
        self.temp_path = self.path.with_name(f"{self.path.name}{TEMP_MARK}{uuid.uuid4().hex[:12]}")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._rows = 0
        self._episodes: list[dict] = []
        self._file = None
        self._memory = io.BytesIO() if in_memory else None
        self._digest = ContentDigest() if content_digest else None
        # Ctrl-C can land anywhere: whatever stops the writer early deletes its temporary file.
        try:
            self._file = h5py.File(self._memory if in_memory else self.temp_path, "w")
            self._create_row_datasets(compression)
            for key, value in {**attrs, schema.ATTR_FORMAT: schema.FORMAT_NAME,
                               schema.ATTR_VERSION: schema.FORMAT_VERSION,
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
        for field in schema.ROW_FIELDS:
            row_shape = field.shape(self.layout)
            # Small per-row fields are cheap; chunk them in long runs so they read in one go.
            chunk_rows = depth_chunk if field.name == "depth" else 4096
            self._file.create_dataset(
                field.name, shape=(0, *row_shape), maxshape=(None, *row_shape), dtype=field.dtype,
                chunks=(chunk_rows, *row_shape), **options,
            )

    def append_episode(self, rows: dict[str, np.ndarray], episode: dict) -> None:
        """``rows``: every row field, already ordered by (agent, step); ``episode``: its table entry."""
        count = len(rows["episode"])
        for field in schema.ROW_FIELDS:
            values = np.asarray(rows[field.name], dtype=field.dtype)
            expected = (count, *field.shape(self.layout))
            if values.shape != expected:
                raise ValueError(f"row field {field.name}: shape {values.shape}, expected {expected}")
            dataset = self._file[field.name]
            dataset.resize(self._rows + count, axis=0)
            dataset[self._rows:] = values
            if self._digest is not None:
                self._digest.update(field.name, values)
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
                group.create_dataset(field.name, data=values)
                if self._digest is not None:
                    self._digest.update(f"{schema.EPISODES_GROUP}/{field.name}", values)
            if self._digest is not None:
                self._file.attrs[schema.ATTR_CONTENT_SHA256] = self._digest.hexdigest()
            self._file.attrs[schema.ATTR_ROWS] = self._rows
            self._file.attrs[schema.ATTR_EPISODE_COUNT] = len(self._episodes)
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

    def __enter__(self) -> "ShardWriter":
        return self

    def __exit__(self, exc_type, exc, traceback) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


class ContentDigest:
    """sha256 of a file's array values, independent of chunking and compression: per array, the
    digest of its C-order bytes (fed in row blocks, in order); then one digest over those."""

    def __init__(self):
        self._arrays: dict[str, "hashlib._Hash"] = {}

    def update(self, name: str, values: np.ndarray) -> None:
        self._arrays.setdefault(name, hashlib.sha256()).update(np.ascontiguousarray(values).tobytes())

    def hexdigest(self) -> str:
        lines = "".join(f"{name}:{digest.hexdigest()}\n" for name, digest in sorted(self._arrays.items()))
        return hashlib.sha256(lines.encode()).hexdigest()


def content_sha256(handle: h5py.File, block_rows: int = 1024) -> str:
    """``ContentDigest`` of an open file's row and episode arrays, read in blocks."""
    digest = ContentDigest()
    for name in [*schema.ROW_FIELD_NAMES, *(f"{schema.EPISODES_GROUP}/{n}" for n in schema.EPISODE_FIELD_NAMES)]:
        dataset = handle[name]
        for start in range(0, dataset.shape[0], block_rows):
            digest.update(name, dataset[start:start + block_rows])
        if dataset.shape[0] == 0:
            digest.update(name, dataset[:])
    return digest.hexdigest()


def open_h5(path: str | Path) -> h5py.File:
    """Open a shard for reading with a chunk cache that holds several stacks' chunks."""
    try:
        import hdf5plugin  # noqa: F401  registers Blosc/Zstd for datasets written with it
    except ImportError:
        pass
    return h5py.File(path, "r", rdcc_nbytes=CHUNK_CACHE_BYTES, rdcc_nslots=10007)


def shard_name(index: int) -> str:
    return f"shard-{index:05d}.h5"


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
    """Yield ``(rows, episode)`` per episode of a shard or packed file, in the form ``append_episode`` takes."""
    with open_h5(path) as handle:
        table = {name: handle[schema.EPISODES_GROUP][name][:] for name in schema.EPISODE_FIELD_NAMES}
        for index in range(len(table["episode"])):
            start, count = int(table["row_start"][index]), int(table["row_count"][index])
            rows = {name: handle[name][start:start + count] for name in schema.ROW_FIELD_NAMES}
            yield rows, {name: values[index] for name, values in table.items()}
