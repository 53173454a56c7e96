"""``crl pretrain``'s settings."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

from crl.config.checks import MAX_SEED, check_ranges, positive
from crl.config.loss import LossConfig
from crl.config.options import Flag
from crl.errors import UserError, check_choice

ACCELERATORS = ("auto", "cpu", "gpu", "cuda", "mps")
PRECISIONS = ("64-true", "32-true", "16-mixed", "bf16-mixed", "16-true", "bf16-true", "64", "32", "16", "bf16")
"""Lightning's precision names."""


@dataclass
class PretrainConfig:
    """``crl pretrain``: the CRL encoder (or an ablation) trained offline on a paired dataset."""

    section: ClassVar[str] = "pretrain"

    data: str = field(default="data/paired", metadata={"role": "input", "flag": Flag(
        "Dataset folder or packed .h5 (default: the config's `data`).", argument=True)})
    out: str = field(default="runs/pretrain", metadata={
        "role": "run", "flag": Flag("Run folder: checkpoints, logs, encoder.pt, probes.")})
    objective: str = field(default="crl", metadata={"role": "arm", "flag": Flag("{objectives}.")})
    """A registered objective (``crl.pretrain.objectives``): ``crl`` (rec + inv + decor), ``rae`` (rec of every view),
    ``rae-flown`` (rec of the flown view only: the paper's SAC+RAE), ``inv`` or ``decor`` (table 8 ablations)."""
    encoder: str | None = field(default=None, metadata={"role": "arm", "flag": Flag(
        "Your own encoder to train, as module:function or file.py:function (docs/extending.md).")})
    """A researcher's own encoder (``crl.external_encoders``) trained with ``objective`` in place of crl's: crl's
    decoder is built on its features for the reconstruction terms, and ``encoder.pt`` records the factory, so
    probe, finetune (frozen) and evaluate take the trained module like crl's own. None: crl's encoder."""
    variants: list[str] | None = field(default=None, metadata={
        "flag": Flag("Comma-separated variants to pair (default: all).")})
    """Variants to pair (default: all the dataset has); inv and crl need two or more."""
    stack: int | None = field(default=None, metadata={"range": (1, 64)})
    """Frames per observation; None takes the dataset's ``sim.stack`` so finetune's spec matches."""
    feature_dim: int = field(default=50, metadata={"range": (1, 4096)})
    max_epochs: int = field(default=20, metadata={"range": (-1, 1_000_000), "role": "resume-safe", "flag": Flag()})
    max_steps: int = field(default=-1, metadata={
        "range": (-1, 10**9), "role": "resume-safe", "flag": Flag("-1: no step limit.")})
    batch_size: int = field(default=128, metadata={"range": (2, 65_536), "flag": Flag("Pairs per batch.")})
    lr: float = field(default=1e-3, metadata={"range": (None, 1.0), "flag": Flag("Adam learning rate.")})
    loss: LossConfig = field(default_factory=LossConfig, metadata={"flag": Flag()})
    """The loss form and its weights; online-crl finetuning from this encoder reads the same
    (``FinetuneConfig.loss``)."""
    decoder_weight_decay: float = field(default=1e-7, metadata={"range": (0.0, 1e6)})
    val_fraction: float = 0.1
    shuffle_block_rows: int = field(default=1, metadata={"range": (1, 4096)})
    """1: a full shuffle of the training items; more: the chunk-aware shuffle of blocks of that many consecutive
    rows (``BlockShuffle``), which decompresses each stored chunk about once per epoch but changes what is learnt:
    8-row blocks at batch 64 left crl's encoder less invariant (docs/dataset.md, "Scale")."""
    num_workers: int = field(default=-1, metadata={"range": (-1, 64), "role": "machine"})
    """DataLoader worker processes; -1: 0 when training on the CPU, 2 on a GPU (measured: docs/pretrain.md,
    "Input pipeline")."""
    accelerator: str = field(default="auto", metadata={"role": "machine"})
    devices: str = field(default="auto", metadata={"role": "machine"})
    num_nodes: int = field(default=1, metadata={"range": (1, 1024), "role": "machine"})
    strategy: str = field(default="auto", metadata={"role": "machine"})
    precision: str = "32-true"
    resume: str | None = field(default=None, metadata={"role": "run", "flag": Flag()})
    """A Lightning ``.ckpt`` to continue, or ``last`` for ``out``'s newest."""
    wandb_project: str | None = None
    """Also log to this Weights & Biases project (extra ``crl[wandb]``; ``WANDB_MODE=offline`` works
    without an account). None: off."""
    wandb_group: str | None = None
    """With ``wandb_project``: the W&B group of this run, so that a study's pretraining runs of one objective show
    together (``crl reproduce`` gives its pretrain stages their objective, ``crl``). None: no group."""
    seed: int = field(default=0, metadata={"range": (0, MAX_SEED), "role": "arm", "flag": Flag()})

    def lightning_devices(self) -> str | int | list[int]:
        """``devices`` as Lightning takes it: 'auto', a count ('2' -> 2) or device indices ('0,1' -> [0, 1])."""
        text = str(self.devices).strip()
        parts = [part.strip() for part in text.split(",")]
        if text == "auto":
            return text
        if all(part.isdigit() for part in parts) and (len(parts) > 1 or int(text) >= 1):
            return [int(part) for part in parts] if len(parts) > 1 else int(text)
        raise UserError(f"devices {self.devices!r} is not valid; use auto, a count such as 2, or indices such as 0,1")

    def validate(self) -> None:
        if self.batch_size is None or self.batch_size < 2:
            raise UserError(f"batch size {self.batch_size} is not valid; the CRL terms need batches of >= 2 pairs")
        positive("lr", self.lr, "a learning rate > 0")
        positive("feature_dim", self.feature_dim, "a feature count >= 1")
        if self.stack is not None:
            positive("stack", self.stack, "a frame count >= 1 (or leave it unset for the dataset's)")
        if self.max_epochs < 1 and self.max_steps < 1:
            raise UserError(f"max_epochs {self.max_epochs} and max_steps {self.max_steps}: give one >= 1")
        positive("num_nodes", self.num_nodes, "a node count >= 1")
        if not 0.0 <= self.val_fraction < 1.0:
            raise UserError(f"val_fraction {self.val_fraction} is outside [0, 1)")
        check_ranges("", self)  # each field's own range (its metadata)
        check_choice("accelerator", self.accelerator, ACCELERATORS)
        check_choice("precision", self.precision, PRECISIONS)
        self.lightning_devices()  # refuses what Lightning could not take
