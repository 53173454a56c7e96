"""The stage protocol: per kind of study stage (collect, pretrain, finetune, evaluate) one object that runs it
(resuming what an interrupted run left), checks the outputs a finished one must have, writes its summary line,
says what it asks of a machine and hands the report what it reads of the stage, so that the plan, both backends,
the markers and the report never test a stage's kind.

A new kind is one subclass registered in ``STAGE_KINDS`` under the name a ``Stage`` carries in ``kind``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

from crl.checksums import sha256_of, verify_checksum
from crl.collect import collect
from crl.data import open_dataset
from crl.data.manifest import MANIFEST_NAME
from crl.errors import UserError
from crl.evaluate import evaluate
from crl.files import set_aside
from crl.finetune import finetune
from crl.jsonio import read_record
from crl.pretrain import pretrain
from crl.registry import Registry
from crl.run_files import (
    CHECKPOINTS_DIR,
    DIVERGED_JSON,
    ENCODER_PT,
    EVALUATIONS_CSV,
    LAST_CKPT,
    LAST_PT,
    METRICS_CSV,
    METRICS_JSON,
    POLICY_PT,
    PROBE_JSON,
    TABLE_MD,
    TRIALS_CSV,
)
from crl.run_identity import Run

GPU_SHARE = 1 / 16
"""GPU a training stage asks for with ``device`` cuda: sixteen stages share one GPU, so that on a node of 16 cores
and one GPU the cores, not the GPU, bound how many train at once (their nets are small: docs/gpu.md)."""


class StageKind(ABC):
    """One kind of stage: its stage function behind ``call``, and what the study needs to know around it."""

    name: ClassVar[str]
    """The ``crl`` command and the ``Stage.kind`` it is registered under."""
    trains: ClassVar[bool] = False
    """It trains a network on ``device``: on CUDA it asks for a share of a GPU."""
    runs_workers: ClassVar[bool] = False
    """It runs its config's ``workers`` processes, so it keeps that many cores busy."""
    seed_role: ClassVar[str | None] = None
    """What REPORT.md's seeds line calls its config's ``seed`` where the study's settings do not list that seed
    (``collection``, ``test``); None for the kinds whose seeds are the study's own (pretrain, finetune)."""
    read_downstream: ClassVar[tuple[str, ...]] = ()
    """The files in its folder that the stages needing it read: their digest is what those stages were made from."""

    def cores(self, config: Any, jobs: int) -> int:
        """Cores the stage keeps busy, at most ``jobs`` (a stage wanting more than the study runs at once could
        never start)."""
        return min(config.workers, jobs) if self.runs_workers else 1

    def resources(self, cores: int, device: str, cluster_cpus: float) -> dict[str, float]:
        """Its Ray request: its cores (at most the cluster's CPUs, else it could never start) and, where it trains on
        CUDA, a GPU share."""
        request = {"num_cpus": min(cores, max(1, int(cluster_cpus)))}
        if self.trains and device.startswith("cuda"):
            request["num_gpus"] = GPU_SHARE
        return request

    def unmodelled_gpu_work(self, config: Any) -> bool:
        """It wants a GPU, and the time model prices it at CPU speed (its time on a GPU is not modelled)."""
        return False

    def command(self, config: Any, config_file: str) -> str:
        """The command line that runs the stage by hand from its saved config."""
        return f"crl {self.name} --config {config_file}"

    def run(self, config: Any, show_progress: bool) -> tuple[str, str | None]:
        """Run the stage (an interrupted one continues from what it kept); its summary line and, when it resumed,
        how."""
        result = self.call(self.resumed(config), show_progress)
        return self.summary(result), self.resume_note(result)

    def resumed(self, config: Any) -> Any:
        """The config to run with: a stage that checkpoints resumes where its last checkpoint is."""
        return config

    @abstractmethod
    def call(self, config: Any, show_progress: bool) -> Any:
        """The stage function."""

    def summary(self, result: Any) -> str:
        return result.summary()

    def resume_note(self, result: Any) -> str | None:
        """How it resumed, for REPORT.md; None when it started afresh."""
        return None

    def outputs_problem(self, config: Any) -> str | None:
        """Why a finished stage's outputs can't be used (missing or damaged), else None; cheap checks only."""
        try:
            return self.check_outputs(Path(config.out))
        except UserError as error:
            return str(error)

    @abstractmethod
    def check_outputs(self, out: Path) -> str | None:
        """What is wrong with the outputs in ``out``, or None; a UserError says it as well."""

    def output_digest(self, config: Any) -> str:
        """One sha256 over the files of ``read_downstream`` (an absent one counts as absent): a stage that needs
        this one records it, and runs again where it has changed."""
        digest = hashlib.sha256()
        for name in self.read_downstream:
            path = Path(config.out) / name
            digest.update(f"{name}:{self.file_digest(path) if path.is_file() else '-'}\n".encode())
        return digest.hexdigest()

    def file_digest(self, path: Path) -> str:
        """What of one such file the stages after it read, as a sha256: its bytes, unless a kind says less."""
        return sha256_of(path)

    def set_aside(self, config: Any) -> Path | None:
        """Before it runs again on other inputs: move what an earlier run left out of the way, where that would
        otherwise be resumed (the new folder name), else None. Kinds that rewrite every output leave it."""
        return None

    def recorded_settings(self, recorded: dict[str, Any], planned: dict[str, Any]) -> dict[str, Any]:
        """A finished stage's stored settings in today's form, to compare with ``planned`` (both plain data)."""
        return recorded

    # What the study report reads of a stage: nothing, where a kind has no such thing.

    def suite(self, config: Any) -> str | None:
        """The scenario suite it flies (its ``metrics.json`` holds the suite's tables)."""
        return None

    def logs_episodes(self, config: Any) -> bool:
        """Its folder holds a log of its training episodes (``metrics.csv``) for the learning-curve figure."""
        return False

    def divergence(self, config: Any) -> str | None:
        """Where its training stopped at a non-finite loss, for REPORT.md."""
        return None

    def probes(self, config: Any) -> dict | None:
        """Its encoder's probe results (``probe.json``), once written."""
        return None


def weights_digest(value) -> str:
    """sha256 of nested dicts and lists of tensors and plain values, whatever their order of insertion."""
    import torch

    digest = hashlib.sha256()

    def feed(item) -> None:
        if isinstance(item, dict):
            for key in sorted(item, key=str):
                digest.update(f"{key!s}:".encode())
                feed(item[key])
        elif isinstance(item, list | tuple):
            for element in item:
                feed(element)
        elif isinstance(item, torch.Tensor):
            tensor = item.detach().cpu().contiguous()
            digest.update(f"{tensor.dtype}{list(tensor.shape)}".encode())
            digest.update(tensor.view(-1).view(torch.uint8).numpy().tobytes() if tensor.numel() else b"")
        else:
            digest.update(json.dumps(item, sort_keys=True, default=str).encode())
        digest.update(b";")

    feed(value)
    return digest.hexdigest()


REDO = "running the stage again"
"""What a damaged output's message advises: the study's next call redoes the stage."""
PROBE_KEYS = ("invariance_ratio", "shape_probe_accuracy", "shape_chance", "d_min_r2", "mean_abs_correlation")
"""What the study report reads of every probe.json."""
RECORD_DAMAGED = "delete the stage's marker in stages/ and run crl reproduce again"
"""What a damaged record the report reads (probe.json, diverged.json) advises."""

STAGE_KINDS: Registry[StageKind] = Registry("stage kind")


def register_kind(cls: type[StageKind]) -> type[StageKind]:
    """Class decorator: register one instance of the kind under its name."""
    STAGE_KINDS.register(cls.name, cls())
    return cls


@register_kind
class CollectStage(StageKind):
    name = "collect"
    runs_workers = True
    seed_role = "collection"
    read_downstream = (MANIFEST_NAME,)

    def output_digest(self, config):
        """The dataset as its manifest names it (its fingerprint, every shard's name and sha256), not the manifest's
        bytes: a rerun that keeps every shard rewrites the manifest and is the same dataset."""
        try:
            manifest = json.loads((Path(config.out) / MANIFEST_NAME).read_text())
            named = [manifest["fingerprint"], *[(shard["name"], shard["sha256"]) for shard in manifest["shards"]]]
        except (OSError, ValueError, KeyError, TypeError):
            named = ["-"]
        return hashlib.sha256(json.dumps(named).encode()).hexdigest()

    def call(self, config, show_progress):
        return collect(config, show_progress=show_progress)

    def resume_note(self, result):
        return f"resumed: kept {result.shards_skipped} complete shard(s)" if result.shards_skipped else None

    def check_outputs(self, out):
        open_dataset(out)  # complete, every shard of its listed size, fingerprint intact
        return None


class TrainingStage(StageKind):
    """A stage that trains: it writes one checksummed weights file and resumes from its last checkpoint."""

    trains = True
    weights: ClassVar[str]
    """The file it writes, checked with its checksum sidecar."""
    checkpoint: ClassVar[str]
    """Its last checkpoint in ``checkpoints/``: where it is, the stage resumes."""
    resume: ClassVar[Any]
    """The config's ``resume`` value that continues from ``checkpoint``."""
    weight_entries: ClassVar[tuple[str, ...]]
    """The entries of ``weights`` that the stages after it use: their digest is its output's (``file_digest``)."""

    def file_digest(self, path):
        """The weights file as its networks and spec, not its bytes: a run redone by resuming its last checkpoint
        writes the same weights with other records beside them (that it resumed), and is the same output."""
        if path.name != self.weights:
            return super().file_digest(path)
        import torch

        try:
            payload = torch.load(path, map_location="cpu", weights_only=True)
            return weights_digest({key: payload.get(key) for key in self.weight_entries})
        except Exception:  # noqa: BLE001 - a file that does not load is damaged: check_outputs says how
            return "-"

    def resumed(self, config):
        if (Path(config.out) / CHECKPOINTS_DIR / self.checkpoint).is_file():
            return dataclasses.replace(config, resume=self.resume)
        return config

    def set_aside(self, config):
        """A training run resumes from its checkpoint, so a run made from other inputs is moved away whole (kept,
        never deleted: it may hold the user's files), and the stage starts afresh."""
        return set_aside(Path(config.out)) if Path(config.out).exists() else None

    def check_outputs(self, out):
        path = out / self.weights
        if not path.is_file():
            return f"{path} is missing"
        verify_checksum(path, path.name, REDO)
        return None


@register_kind
class PretrainStage(TrainingStage):
    name = "pretrain"
    weights, checkpoint, resume = ENCODER_PT, LAST_CKPT, "last"
    weight_entries = ("spec", "encoder", "decoder")
    read_downstream = (ENCODER_PT,)

    def command(self, config, config_file):
        return f"crl pretrain {config.data} --config {config_file}"

    def call(self, config, show_progress):
        return pretrain(config, show_progress=show_progress)

    def summary(self, result):
        return f"{result.encoder_path} (step {result.global_step})"

    def resume_note(self, result):
        if result.resumed_from:
            return f"resumed from {Path(result.resumed_from).name} (weights, optimizer and step restored by Lightning)"
        return None

    def probes(self, config):
        path = Path(config.out) / PROBE_JSON
        return read_record(path, PROBE_JSON, RECORD_DAMAGED, keys=PROBE_KEYS) if path.is_file() else None


@register_kind
class FinetuneStage(TrainingStage):
    name = "finetune"
    weights, checkpoint, resume = POLICY_PT, LAST_PT, True
    weight_entries = ("spec", "encoder", "encoder_factory", "actor")
    read_downstream = (POLICY_PT, EVALUATIONS_CSV)  # RUN:best flies the validation evaluations.csv selects

    def call(self, config, show_progress):
        return finetune(config, show_progress=show_progress)

    def resume_note(self, result):
        return result.resume_note

    def logs_episodes(self, config):
        return (Path(config.out) / METRICS_CSV).is_file()

    def divergence(self, config):
        path = Path(config.out) / DIVERGED_JSON
        if not path.is_file():
            return None
        record = read_record(path, DIVERGED_JSON, RECORD_DAMAGED, keys=("episode", "updates"))
        return f"diverged in episode {record['episode']} (update {record['updates']}); its validated best is tested"

    def unmodelled_gpu_work(self, config):
        return config.mode_name != "frozen"  # SAC on images: online-crl and scratch


@register_kind
class EvaluateStage(StageKind):
    name = "evaluate"
    runs_workers = True
    seed_role = "test"
    outputs: ClassVar[tuple[str, ...]] = (METRICS_JSON, TABLE_MD)
    read_downstream = (METRICS_JSON, TRIALS_CSV)

    def call(self, config, show_progress):
        return evaluate(config, show_progress=show_progress)

    def check_outputs(self, out):
        for name in self.outputs:
            if not (out / name).is_file():
                return f"{out / name} is missing"
            verify_checksum(out / name, name, REDO)  # an edited number in metrics.json must not reach the report
        try:
            json.loads((out / METRICS_JSON).read_text())
        except (json.JSONDecodeError, UnicodeDecodeError):
            return f"{out / METRICS_JSON} is not valid JSON"
        if (out / TRIALS_CSV).is_file():  # the study report reads it: a damaged one reruns the stage
            verify_checksum(out / TRIALS_CSV, TRIALS_CSV, REDO)
        return None

    def suite(self, config):
        return config.suite

    def recorded_settings(self, recorded, planned):
        """A study from before policy entries carried their run wrote ``LABEL=SOURCE``: the same label and source
        as a planned entry is that entry (its run is what the plan says; trials.csv's reader derives the rest)."""
        def upgraded(old, new):
            if isinstance(old, str) and isinstance(new, dict) and old == f"{new.get('label')}={new.get('source')}":
                return new
            return old

        entries, now = recorded.get("policies"), planned.get("policies")
        if not isinstance(entries, list) or not isinstance(now, list) or len(entries) != len(now):
            return recorded
        return {**recorded, "policies": [upgraded(old, new) for old, new in zip(entries, now)]}


@dataclass
class Stage:
    id: str
    kind: str
    """Its name in ``STAGE_KINDS``: ``protocol`` is what it does."""
    config: Any
    describe: str
    estimate_s: float
    command: str
    needs: tuple[str, ...] = ()
    """Stages that must finish first (their outputs are this stage's inputs)."""
    cores: int = 1
    """Cores it keeps busy (``StageKind.cores``: collection and evaluation run ``workers`` processes)."""
    run: Run | None = None
    """A finetune stage's run: what evaluate writes into its trials and the report pairs runs by."""
    study: str = ""
    """The study folder it writes inside, whose lock ``crl reproduce`` holds while it runs (``locks.writing_for``)."""

    @property
    def protocol(self) -> StageKind:
        """How a stage of this kind runs, resumes, checks its outputs and asks for resources."""
        return STAGE_KINDS.get(self.kind)
