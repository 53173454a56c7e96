"""A byte-region fault injector over every kind of file crl writes and later trusts.

Each region of each artifact (a shard's superblock, object headers, other metadata, episode table and arrays;
the same in a packed file; the manifest; the torch zip files and their sha256 sidecars; config.yaml; the CSV
logs) gets a flipped bit and a smashed byte, one at a time, and the command that trusts the file reads the
damaged copy. It must refuse in one line (exit 1 or 2, no traceback) or give the intact copy's output, byte for
byte. ``crl data check`` names each problem on its own line; ``crl data info`` may describe the file as damaged
instead of refusing (that is its job). Commands run through crl's entry point in this process (``invoke``), so
the matrix costs no interpreter start-ups; a reference run on an intact copy is made only when a damaged copy
is accepted.
"""

from __future__ import annotations

import hashlib
import random
import re
import shutil
import subprocess
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import h5py
import pytest

from crl.errors import UserError

from .faults_helpers import invoke

pytestmark = pytest.mark.xdist_group("test_faults_injection")  # its module fixtures are built once, on one worker

FLIPS = (0x01, 0xFF)
"""One flipped bit (how case 5 was found) and one smashed byte."""


def sample(offsets, count: int, seed: int = 25) -> list[int]:
    offsets = sorted(set(offsets))
    return sorted(random.Random(seed).sample(offsets, min(count, len(offsets))))


# ---------------------------------------------------------------- regions of each kind of file
def hdf5_regions(path: Path, dense: bool = False) -> dict[str, list[int]]:
    """Superblock, object headers, other metadata (heaps, B-trees, attributes), episode table, row arrays."""
    data, headers = {}, {}
    with h5py.File(path, "r") as handle:
        def visit(name, item):
            if isinstance(item, h5py.Dataset):
                data[name] = [(c.byte_offset, c.size) for c in
                              (item.id.get_chunk_info(i) for i in range(item.id.get_num_chunks()))]
                headers[name] = h5py.h5o.get_info(item.id).addr

        handle.visititems(visit)
    size = path.stat().st_size
    in_data = {offset for spans in data.values() for start, length in spans for offset in range(start, start + length)}
    header_bytes = [headers[name] + k for name in ("depth", "d_min", "episodes/reset_seed") for k in range(0, 160)]
    metadata = [offset for offset in range(96, size) if offset not in in_data]
    table = [start + length // 2 for name, spans in data.items() if name.startswith("episodes/")
             for start, length in spans]
    arrays = [start + length // 2 for name, spans in data.items() if not name.startswith("episodes/")
              for start, length in spans[:1]]
    if dense:
        return {"metadata": metadata[::61]}
    return {"superblock": sample(range(96), 3), "object headers": sample(header_bytes, 6),
            "metadata": sample(metadata, 6), "episode table": sample(table, 4), "arrays": sample(arrays, 3)}


def text_regions(path: Path, anchors: dict[str, str]) -> dict[str, list[int]]:
    """The first character after each anchor (a regular expression) in a text file, and its first and last byte."""
    text = path.read_text()
    regions = {name: [match.end() for match in re.finditer(anchor, text)][:2] for name, anchor in anchors.items()}
    return {"ends": [0, len(text) - 1], **regions}


def zip_regions(path: Path) -> dict[str, list[int]]:
    """A torch file's local headers, pickle, tensor bytes, central directory and end record; its sidecar's digest."""
    with zipfile.ZipFile(path) as archive:
        records = archive.infolist()
        start_dir = archive.start_dir
    pickle = next(r for r in records if r.filename.endswith("data.pkl"))
    tensors = max(records, key=lambda r: r.compress_size)

    def body(record):
        return record.header_offset + 30 + len(record.filename.encode()) + len(record.extra)

    size = path.stat().st_size
    return {"local header": [records[0].header_offset + 14, tensors.header_offset + 26],
            "pickle": [body(pickle) + pickle.compress_size // 2],
            "tensor bytes": [body(tensors), body(tensors) + tensors.compress_size // 2],
            "central directory": [start_dir + 16, start_dir + 46], "end record": [size - 6, size - 12],
            "sidecar digest": [-1]}  # -1: the sidecar's first byte


MANIFEST_ANCHORS = {"config": r'"config": \{\s*"', "seed": r'"base": ', "rows": r'"rows": ',
                    "shard entry": r'"sha256": "', "variants": r'"variants": \[\s*"', "structure": r'"shards": '}
YAML_ANCHORS = {"key": r"\nseed", "value": r"\nseed: ", "section": r"\nsim:", "indentation": r"\n "}
CSV_ANCHORS = {"header": r"^", "episode": r"\n\d+,", "number": r"\n[^\n]*?,0\.", "line break": r"\n"}


# ---------------------------------------------------------------- a copy of every artifact, per flip if written to
Workspace = Path
"""A folder of copies named as in ``originals``: paired/, packed.h5, pretrain/, finetune/, evaluation/."""


@pytest.fixture(scope="module")
def originals(smoke_dataset, smoke_encoder, smoke_policy, tmp_path_factory) -> Workspace:
    """The session's smoke artifacts in one workspace (never damaged), with a packed file and an evaluation."""
    from crl.config import EvaluateConfig, build
    from crl.data import pack
    from crl.evaluate import evaluate

    root = tmp_path_factory.mktemp("originals")
    shutil.copytree(smoke_dataset, root / "paired")
    shutil.copytree(smoke_encoder.parent, root / "pretrain")
    shutil.copytree(smoke_policy.parent, root / "finetune")
    pack(root / "paired", root / "packed.h5")
    evaluate(build(EvaluateConfig, "smoke", policies=["scripted"], out=str(root / "evaluation"), episodes=1, seeds=1,
                   plots=False), show_progress=False)
    return root


def copy_workspace(originals: Workspace, root: Path, parts: tuple[str, ...]) -> Workspace:
    root.mkdir()
    for part in parts:
        source = originals / part
        (shutil.copytree if source.is_dir() else shutil.copy2)(source, root / part)
    return root


# ---------------------------------------------------------------- the readers that trust them
def in_process(read: Callable[[], str]) -> subprocess.CompletedProcess:
    """A library reader as the CLI would end it: a UserError exit 2, an OSError exit 1, anything else a traceback."""
    import traceback

    try:
        return subprocess.CompletedProcess([], 0, read(), "")
    except UserError as error:
        return subprocess.CompletedProcess([], 2, "", f"error: {error}")
    except OSError as error:
        return subprocess.CompletedProcess([], 1, "", f"error: {error}")
    except Exception:  # noqa: BLE001
        return subprocess.CompletedProcess([], "traceback", "", traceback.format_exc())


def read_pairs(path: Path) -> subprocess.CompletedProcess:
    """What pretrain reads: every item of the dataset, as one digest."""
    from crl.data import PairedDepthDataset

    def read() -> str:
        dataset = PairedDepthDataset(path, 4, split="all")
        digest = hashlib.sha256()
        for item in dataset.__getitems__(list(range(len(dataset)))):
            for name in sorted(item):
                digest.update(item[name].numpy().tobytes())
        dataset.close()
        return digest.hexdigest()

    return in_process(read)


def read_trials(path: Path) -> subprocess.CompletedProcess:
    from crl.evaluate.trials_file import read_trials as read

    return in_process(lambda: repr(read(path)))


EVALUATE = ("--episodes", 1, "--seeds", 1, "--set", "plots=false", "--quiet")
FINETUNE = ("--encoder-mode", "frozen", "--no-progress", "--quiet")


@dataclass(frozen=True)
class Reader:
    run: Callable[[Workspace, Path], subprocess.CompletedProcess]
    """(workspace, an output folder of its own) -> the command's outcome."""
    outputs: tuple[str, ...] = ()
    """Files under the output folder that must be byte-identical; none: its stdout must be."""
    writes: bool = False
    """It writes into the workspace (a resume): each flip gets a fresh copy."""


READERS = {
    "data check": Reader(lambda w, _: invoke("data", "check", w / "paired")),
    "data info": Reader(lambda w, _: invoke("data", "info", w / "paired")),
    "dataset reader": Reader(lambda w, _: read_pairs(w / "paired")),
    "packed check": Reader(lambda w, _: invoke("data", "check", w / "packed.h5")),
    "packed info": Reader(lambda w, _: invoke("data", "info", w / "packed.h5")),
    "packed reader": Reader(lambda w, _: read_pairs(w / "packed.h5")),
    "finetune --encoder": Reader(lambda w, out: invoke("finetune", "--encoder", w / "pretrain" / "encoder.pt",
                                                       "--out", out, "--episodes", 1, *FINETUNE), ("policy.pt",)),
    "evaluate": Reader(lambda w, out: invoke("evaluate", "--policy", w / "finetune" / "policy.pt",
                                             "--out", out, *EVALUATE), ("trials.csv",)),
    "evaluate RUN:last": Reader(lambda w, out: invoke("evaluate", "--policy", f"a={w / 'finetune'}:last", "--out", out,
                                                      *EVALUATE), ("trials.csv",)),
    "finetune --resume": Reader(lambda w, out: invoke("finetune", "--encoder", w / "pretrain" / "encoder.pt", "--out",
                                                      w / "finetune", "--episodes", 2, "--resume", *FINETUNE),
                                writes=True),
    "pretrain --resume": Reader(lambda w, out: invoke("pretrain", w / "paired", "--out", w / "pretrain",
                                                      "--resume", "last", "--max-steps", 2, "--quiet"), writes=True),
    "study report's read_trials": Reader(lambda w, _: read_trials(w / "evaluation" / "trials.csv")),
}
"""``finetune --resume`` and ``pretrain --resume`` resume at the end of the run, so an accepted copy writes the
run's files again: those must then be byte-identical (``RESUME_OUTPUTS``)."""
RESUME_OUTPUTS = {"finetune --resume": ("finetune/policy.pt",), "pretrain --resume": ("pretrain/encoder.pt",)}


@dataclass(frozen=True)
class Target:
    file: Callable[[Workspace], Path]
    regions: Callable[[Path], dict[str, list[int]]]
    parts: tuple[str, ...]
    """The workspace parts the file and its readers need."""


TARGETS = {
    "shard": Target(lambda w: w / "paired" / "shards" / "shard-00000.h5", hdf5_regions, ("paired",)),
    "shard (dense)": Target(lambda w: w / "paired" / "shards" / "shard-00000.h5",
                            lambda p: hdf5_regions(p, dense=True), ("paired",)),
    "packed dataset": Target(lambda w: w / "packed.h5", hdf5_regions, ("packed.h5",)),
    "manifest": Target(lambda w: w / "paired" / "manifest.json", lambda p: text_regions(p, MANIFEST_ANCHORS),
                       ("paired",)),
    "encoder file": Target(lambda w: w / "pretrain" / "encoder.pt", zip_regions, ("pretrain",)),
    "policy file": Target(lambda w: w / "finetune" / "policy.pt", zip_regions, ("finetune",)),
    "finetune checkpoint": Target(lambda w: w / "finetune" / "checkpoints" / "last.pt", zip_regions,
                                  ("pretrain", "finetune")),
    "pretrain checkpoint": Target(lambda w: w / "pretrain" / "checkpoints" / "last.ckpt",
                                  lambda p: {k: v for k, v in zip_regions(p).items() if k != "sidecar digest"},
                                  ("paired", "pretrain")),
    "pretrain config.yaml": Target(lambda w: w / "pretrain" / "config.yaml", lambda p: text_regions(p, YAML_ANCHORS),
                                   ("paired", "pretrain")),
    "finetune config.yaml": Target(lambda w: w / "finetune" / "config.yaml", lambda p: text_regions(p, YAML_ANCHORS),
                                   ("pretrain", "finetune")),
    "evaluations.csv": Target(lambda w: w / "finetune" / "evaluations.csv", lambda p: text_regions(p, CSV_ANCHORS),
                              ("finetune",)),
    "trials.csv": Target(lambda w: w / "evaluation" / "trials.csv",
                         lambda p: {**text_regions(p, CSV_ANCHORS), "sidecar digest": [-1]}, ("evaluation",)),
}

slow = pytest.mark.slow
exhaustive = [pytest.mark.slow, pytest.mark.exhaustive]
"""Sweeps of every region of a large file, or resumes per flip: 5-20 min each, run with ``pytest -m exhaustive``.
Known open (docs/reliability.md): dense shard metadata flips that change ``data info``'s output, damaged
``last.ckpt`` / ``config.yaml`` resumes that finish with another encoder."""
CASES = [
    # a listed shard's sha256 refuses any flip: long, not telling
    pytest.param("shard", "data check", marks=exhaustive),
    *(pytest.param("shard", reader) for reader in ("data info", "dataset reader")),
    pytest.param("shard (dense)", "dataset reader", marks=exhaustive),
    pytest.param("shard (dense)", "data info", marks=exhaustive),
    *(pytest.param("packed dataset", reader) for reader in ("packed check", "packed info", "packed reader")),
    *(pytest.param("manifest", reader) for reader in ("data check", "data info", "dataset reader")),
    pytest.param("encoder file", "finetune --encoder"),
    pytest.param("policy file", "evaluate"),
    pytest.param("finetune checkpoint", "finetune --resume"),
    pytest.param("pretrain checkpoint", "pretrain --resume", marks=exhaustive),
    pytest.param("pretrain config.yaml", "pretrain --resume", marks=exhaustive),
    pytest.param("finetune config.yaml", "finetune --resume", marks=exhaustive),
    pytest.param("evaluations.csv", "evaluate RUN:last", marks=exhaustive),
    pytest.param("trials.csv", "study report's read_trials"),  # its sidecar refuses a flip that keeps the CSV whole
]


def refused_in_one_line(result: subprocess.CompletedProcess, reader: str) -> bool:
    if result.returncode not in (1, 2) or "Traceback" in result.stderr:
        return False
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    if reader.endswith("check"):  # one line per problem, then the count
        return bool(lines) and all(line.startswith("problem: ") for line in lines[:-1])
    return len(lines) == 1


def described_as_damaged(result: subprocess.CompletedProcess, reader: str) -> bool:
    status = next((line for line in result.stdout.splitlines() if line.startswith("status")), "")
    return reader.endswith("info") and result.returncode == 0 and "damaged: " in status and "crl data check" in status


@pytest.mark.parametrize("target_name, reader_name", CASES)
def test_a_damaged_region_is_refused_in_one_line_or_changes_nothing(originals, tmp_path, target_name, reader_name):
    target, reader = TARGETS[target_name], READERS[reader_name]
    parts = target.parts
    counter = iter(range(10**6))

    def fresh() -> Workspace:
        return copy_workspace(originals, tmp_path / f"w{next(counter)}", parts)

    def outcome(workspace: Workspace) -> tuple:
        """What must be the same as on the intact copy: the stdout, without the workspace's path, or the files."""
        out = workspace / "out"
        result = reader.run(workspace, out)
        files = [out / name for name in reader.outputs] + [workspace / n for n in RESUME_OUTPUTS.get(reader_name, ())]
        if files:
            return result, tuple(f.read_bytes() if f.is_file() else None for f in files)
        return result, result.stdout.replace(str(workspace), "<workspace>")

    shared = None if reader.writes else fresh()  # a reader that only reads sees each flip undone after it
    reference, failures = [], []
    for region, offsets in target.regions(target.file(originals)).items():
        for offset in offsets:
            for mask in FLIPS:
                workspace = shared or fresh()
                path = target.file(workspace)
                damaged = path.with_name(path.name + ".sha256") if offset < 0 else path
                original = damaged.read_bytes()
                data = bytearray(original)
                data[max(offset, 0)] ^= mask
                damaged.write_bytes(bytes(data))
                result, seen = outcome(workspace)
                damaged.write_bytes(original)
                if refused_in_one_line(result, reader_name) or described_as_damaged(result, reader_name):
                    continue
                if result.returncode == 0:
                    reference = reference or [outcome(fresh())[1]]
                    if seen == reference[0]:
                        continue
                failures.append(f"{region} @{offset} ^{mask:#04x}: exit {result.returncode}, "
                                f"{(result.stderr.strip().splitlines() or ['output differs'])[-1][:200]}")
    assert not failures, "\n".join(failures)

