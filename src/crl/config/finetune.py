"""``crl finetune``'s settings (paper table 4)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

from crl.config.checks import MAX_REPLAY, MAX_SEED, Above, check_device, check_ranges
from crl.config.collect import INTERVENTION_VARIANTS
from crl.config.loss import LossConfig
from crl.config.options import Flag
from crl.config.sim import SimConfig
from crl.errors import UserError, check_choice

ENCODER_MODES = ("frozen", "slow", "scratch", "online-crl")
PRETRAINED_ENCODER_MODES = ("frozen", "slow")
"""Encoder modes that need ``--encoder``; ``online-crl`` may start from one, ``scratch`` never does."""
RANDOM_ENCODER = "random"
"""``--encoder random``: no file, the agent's seeded initial encoder weights."""
PRETRAINED_METHOD = "crl"
"""The method that flies a pretrained (or online-CRL) encoder; every other registered finetune method
(``crl.finetune.methods``: SAC+RAE and the table 7 techniques on it) trains its encoder from scratch."""


@dataclass
class FinetuneConfig:
    """``crl finetune``: online SAC for every UAV on top of a (pretrained) encoder. Table 4 defaults."""

    section: ClassVar[str] = "finetune"

    sim: SimConfig = field(default_factory=SimConfig)
    """The training scene: cube obstacles and clear weather by default, as the paper trains."""
    out: str = field(default="runs/finetune", metadata={
        "role": "run", "flag": Flag("Run folder, e.g. runs/NAME: checkpoints, logs, policy.pt.")})
    encoder: str | None = field(default=None, metadata={
        "role": "input", "flag": Flag("encoder.pt from `crl pretrain` (frozen, slow, online-crl).")})
    """``encoder.pt`` from ``crl pretrain``: needed by ``frozen`` and ``slow``, optional for ``online-crl``;
    ``random``: a randomly initialised encoder (seeded by the run's ``init`` stream), the study's lower anchor under
    ``frozen``: what SAC learns from features that know nothing of depth."""
    encoder_mode: str | None = field(default=None, metadata={
        "role": "arm", "flag": Flag("{encoder_modes} (default: frozen; scratch for baselines).")})
    """``frozen`` (features in the replay), ``slow``, ``scratch`` (SAC+RAE) or ``online-crl`` (algorithm 1);
    unset: ``scratch`` for the baseline methods, else ``frozen``."""
    method: str | None = field(default=None, metadata={
        "role": "arm", "flag": Flag("{methods} (table 7's baselines train SAC+RAE from scratch).")})
    """A registered finetune method: ``crl``, or a table 7 baseline: ``rae`` (SAC+RAE), ``autoaugment``, ``drac`` or
    ``se`` (SAC+RAE plus augmented replay, the DrAC regulariser or squeeze-excitation blocks); unset: ``rae`` for
    scratch, else ``crl``."""
    algorithm: str = field(default="sac", metadata={
        "role": "arm", "flag": Flag("How the policy head is trained: {algorithms}.")})
    """A registered training algorithm (``crl.finetune.algorithms``): ``sac`` (the paper's online SAC) or ``dagger``
    (imitation of the oracle on a frozen encoder: the student flies, the oracle labels every visited state, the actor
    regresses on the aggregate)."""
    algorithm_settings: dict[str, dict[str, Any]] = field(default_factory=dict)
    """An algorithm's own settings by its name, e.g. ``{dagger: {oracle_share: 0.5}}``; each algorithm registers
    their fields and defaults, and a run records its algorithm's in full."""
    input_pooling: int = field(default=1, metadata={"role": "arm"})
    """Feed the encoder depth averaged over blocks of this many pixels square (1: the intact view; the image size:
    each frame's mean depth alone): an encoder known to carry less, the study's positive control. Recorded in the
    policy's encoder spec, so evaluation sees the same."""
    online_objective: str | None = field(default=None, metadata={"role": "arm"})
    """online-crl: the representation loss kept online, ``crl``, ``rae``, ``inv`` or ``decor``; unset: the
    pretrained encoder's own objective (``crl`` without an encoder)."""
    method_settings: dict[str, dict[str, Any]] = field(default_factory=dict)
    """A method's own settings by its name, e.g. ``{drac: {coef: 0.3}}`` (``--set method_settings.drac.coef=0.3``);
    each method registers their fields, defaults and checks (``crl.finetune.methods``), and a run records its
    method's in full."""
    feature_dim: int = field(default=50, metadata={"range": (1, 4096)})
    """Feature size of a scratch encoder (a pretrained encoder brings its own)."""
    episodes: int = field(default=150, metadata={
        "range": (1, 1_000_000), "role": "resume-safe", "flag": Flag("Training episodes (all UAVs fly each).")})
    updates_per_episode: int = field(default=400, metadata={"range": (1, 1_000_000)})
    """Table 4 "update times": SAC updates after each episode."""
    batch_size: int = field(default=128, metadata={"range": (1, 65_536)})
    replay_capacity: int = field(default=20_000, metadata={"range": (1, MAX_REPLAY)})
    warmup_episodes: int = field(default=5, metadata={"range": (0, 1_000_000)})
    """Episodes flown with uniform random actions before the policy acts (updates run from the first)."""
    gamma: float = field(default=0.99, metadata={"range": (0.0, 1.0)})
    lr: float = field(default=1e-3, metadata={"range": (Above(0.0), 1.0)})
    """Actor and critic learning rate; also the encoder's and decoder's in scratch and online-crl (SAC+AE)."""
    encoder_lr: float = field(default=1e-4, metadata={"range": (Above(0.0), 1.0)})
    """The ``slow`` mode's encoder learning rate."""
    alpha_lr: float = field(default=1e-4, metadata={"range": (Above(0.0), 1.0)})
    init_temperature: float = field(default=0.1, metadata={"range": (Above(0.0), 1e3)})
    tau_q: float = field(default=0.01, metadata={"range": (0.0, 1.0)})
    tau_encoder: float = field(default=0.05, metadata={"range": (0.0, 1.0)})
    critic_target_update_every: int = field(default=2, metadata={"range": (1, 1_000_000)})
    actor_update_every: int = field(default=2, metadata={"range": (1, 1_000_000)})
    log_std_min: float = field(default=-10.0, metadata={"range": (-100.0, 100.0)})
    log_std_max: float = field(default=2.0, metadata={"range": (-100.0, 100.0)})
    hidden_dim: int = field(default=1024, metadata={"range": (1, 65_536)})
    loss: LossConfig | None = None
    """scratch and online-crl: the representation loss (form and weights); unset: the pretrained encoder's own
    (``PretrainConfig.loss`` stored in its file), else the defaults, so pretraining and online CRL share one home."""
    decoder_weight_decay: float = field(default=1e-7, metadata={"range": (0.0, 1e6)})
    intervention_variants: list[str] = field(default_factory=lambda: list(INTERVENTION_VARIANTS))
    """online-crl: shapes every instant is rendered with; the flown shape's view is the observation itself."""
    eval_every: int = field(default=0, metadata={"range": (0, 1_000_000), "role": "resume-safe"})
    """Validation every this many episodes (and before the first and after the last); 0: only after."""
    eval_episodes: int = field(default=10, metadata={"range": (0, 100_000), "role": "resume-safe"})
    """Episodes per validation (the ``validation`` seed stream, never trained on, never tested on); 0: none.
    Every validation keeps its policy, for checkpoint selection (``crl evaluate --policy RUN:best``)."""
    validation_weathers: list[str] = field(default_factory=lambda: ["clear", "rain"])
    """Validation scenes: the seen shapes in these (seen) weathers in turn; the unseen conditions are the
    test's, and selecting a checkpoint on them would leak it."""
    validation_shapes: list[str] = field(default_factory=lambda: ["cube", "sphere"],
                                         metadata={"absent_means": ["cube"]})
    """Seen obstacle shapes validation flies in turn (episode k: shape k mod n), so that selection rewards
    avoiding both seen shapes (a run stored before this field validated on the cube alone)."""
    keep_on_divergence: bool = False
    """At a non-finite loss, stop training but keep what was validated before it (``RUN:best`` selects among
    those) and record the divergence in ``diverged.json`` instead of failing: a study of many runs survives one
    unstable run and counts it (``crl reproduce`` sets it). Off: the run fails with the loss named."""
    checkpoint_every: int = field(default=10, metadata={"range": (1, 1_000_000), "role": "resume-safe"})
    save_replay: bool = field(default=False, metadata={"role": "resume-safe"})
    """Also keep the replay buffer with each checkpoint, so that --resume continues exactly."""
    device: str = field(default="auto", metadata={"role": "machine", "flag": Flag()})
    """``cpu``, ``cuda``, ``cuda:N`` or ``auto`` (CUDA when present)."""
    torch_threads: int = field(default=1, metadata={"range": (0, 1024), "role": "machine"})
    """CPU threads for torch (0: torch's default); one is fastest on a small CPU machine
    (measured: docs/finetune.md)."""
    resume: bool = field(default=False, metadata={"role": "run", "flag": Flag()})
    """Continue the run in ``out`` from its last checkpoint."""
    wandb_project: str | None = None
    """Also log to this Weights & Biases project (extra ``crl[wandb]``; ``WANDB_MODE=offline`` works
    without an account). None: off."""
    wandb_group: str | None = None
    """With ``wandb_project``: the W&B group of this run, so that the runs of one arm of a study show together
    (``crl reproduce`` gives its finetune stages their arm's label, ``crl-frozen``). None: no group."""
    seed: int = field(default=0, metadata={"range": (0, MAX_SEED), "role": "arm", "flag": Flag()})

    def validate(self) -> None:
        if not 1 <= self.input_pooling <= self.sim.image_size:  # its range is the image's, not a constant
            raise UserError(f"input_pooling {self.input_pooling} does not fit the {self.sim.image_size} px image; "
                            f"give 1..{self.sim.image_size} (the image size: each frame's mean depth)")
        if self.encoder_mode is not None:
            check_choice("encoder mode", self.encoder_mode, ENCODER_MODES)
        mode, method = self.mode_name, self.method_name
        if method != PRETRAINED_METHOD and mode != "scratch":
            raise UserError(
                f"method {method!r} is SAC+RAE-based and trains its encoder from scratch, but encoder mode is "
                f"{mode!r}; drop --encoder-mode (or give scratch), or choose --method crl"
            )
        if method == PRETRAINED_METHOD and mode == "scratch":
            raise UserError("encoder mode 'scratch' is the SAC+RAE baseline; give --method rae (or leave it out), "
                            "or choose frozen, slow or online-crl for crl")
        if mode in PRETRAINED_ENCODER_MODES and not self.encoder:
            raise UserError(
                f"encoder mode {mode!r} needs --encoder PATH (the encoder.pt from `crl pretrain`); "
                "or choose --encoder-mode scratch or online-crl"
            )
        if mode == "scratch" and self.encoder:
            raise UserError(
                f"encoder mode 'scratch' starts from random weights but --encoder {self.encoder!r} was given; "
                "drop --encoder or choose frozen, slow or online-crl"
            )
        check_ranges("", self)  # each field's own range (its metadata)
        if self.batch_size > self.replay_capacity:
            raise UserError(f"batch size {self.batch_size} is larger than the replay capacity {self.replay_capacity}")
        if not self.log_std_min < self.log_std_max:
            raise UserError(f"log-std bounds [{self.log_std_min}, {self.log_std_max}] must satisfy min < max")
        if not self.validation_weathers:
            raise UserError("validation_weathers is empty; give at least one seen weather, e.g. clear,rain")
        if not self.validation_shapes or "mixed" in self.validation_shapes or "none" in self.validation_shapes:
            raise UserError(f"validation_shapes {self.validation_shapes} is not valid; "
                            "name seen shapes, e.g. cube,sphere")
        check_device(self.device)

    @property
    def mode_name(self) -> str:
        if self.encoder_mode is not None:
            return self.encoder_mode
        return "frozen" if self.method in (None, PRETRAINED_METHOD) else "scratch"

    @property
    def method_name(self) -> str:
        return self.method or ("rae" if self.mode_name == "scratch" else PRETRAINED_METHOD)
