"""Networks shared by pretrain and finetune: the SAC+AE encoder and decoder, the SAC actor and critic.

Architecture and initialisation follow ``pytorch_sac_ae`` (Yarats et al.) with the authors'
sizes: 4 conv layers of 32 filters (first stride 2, no padding), a 50-d feature through
LayerNorm and tanh, a mirrored decoder, and 1024-1024 MLP heads on [features, goal, velocity].

The encoder takes depth in metres; it clips and scales it to [0, 1] itself with the range in
its ``EncoderSpec``, so every caller feeds the same raw observations the simulator produces.
An exported encoder file holds the spec beside the weights; loading checks it against what the
caller will feed (``load_encoder(path, expected_spec)``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import torch
from torch import nn
from torch.nn import functional as F

from crl.artifacts import ArtifactFormat, holding, read_artifact, write_artifact
from crl.errors import UserError

ENCODER_FILE = ArtifactFormat("crl-encoder", 1, "encoder file", "pass the encoder.pt that `crl pretrain` wrote",
                              damaged_hint="pretrain it again (or restore the file)")


@dataclass(frozen=True)
class EncoderSpec:
    """What an encoder was built for: the input it expects and its architecture.

    The input fields (``INPUT_FIELDS``) must match the observations fed to it; the rest only
    rebuild the same network when loading.
    """

    image_size: int = 84
    stack: int = 4
    """Consecutive depth frames per observation (the conv input channels)."""
    depth_min: float = 0.2
    depth_max: float = 20.0
    """Depth in metres is clipped to [depth_min, depth_max] and scaled to [0, 1]."""
    depth_mode: str = "perspective"
    """``perspective`` or ``planar`` depth, as the simulator renders it."""
    feature_dim: int = 50
    num_layers: int = 4
    num_filters: int = 32
    input_pooling: int = 1
    """Depth averaged over blocks of this many pixels square before the convs (1: none): the study's positive
    control, an encoder that sees less (``FinetuneConfig.input_pooling``)."""

    INPUT_FIELDS: ClassVar[tuple[str, ...]] = ("image_size", "stack", "depth_min", "depth_max", "depth_mode")

    @classmethod
    def from_sim(cls, sim, **architecture) -> EncoderSpec:
        """The spec for observations from a ``crl.config.SimConfig``."""
        return cls(
            image_size=int(sim.image_size), stack=int(sim.stack), depth_min=float(sim.depth_min),
            depth_max=float(sim.depth_max), depth_mode=str(sim.depth_mode), **architecture,
        )

    @classmethod
    def for_dataset(cls, dataset, **architecture) -> EncoderSpec:
        """The spec for a ``PairedDepthDataset``'s stacks (its sim config's depth range and mode)."""
        spec = cls.from_sim(dataset.sim_config, **architecture)
        return dataclasses.replace(spec, image_size=int(dataset.image_size), stack=int(dataset.stack))

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> EncoderSpec:
        known = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in known})

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def input_mismatches(self, other: EncoderSpec) -> list[str]:
        """Names of the input fields that differ between the two specs."""
        return [name for name in self.INPUT_FIELDS if _differs(getattr(self, name), getattr(other, name))]

    def describe(self) -> str:
        return (
            f"{self.image_size}x{self.image_size} px, stack {self.stack}, depth "
            f"[{self.depth_min:g}, {self.depth_max:g}] m {self.depth_mode}, features {self.feature_dim}"
        )

    @property
    def conv_output_size(self) -> int:
        """Side of the last conv feature map (84 -> 35 with 4 layers)."""
        return conv_output_size(self.image_size, self.num_layers)


def _differs(a, b) -> bool:
    if isinstance(a, float) or isinstance(b, float):
        return not math.isclose(float(a), float(b), rel_tol=1e-6, abs_tol=1e-9)
    return a != b


def conv_output_size(image_size: int, num_layers: int) -> int:
    """Side after one stride-2 and ``num_layers - 1`` stride-1 unpadded 3x3 convolutions."""
    size = (image_size - 3) // 2 + 1 - 2 * (num_layers - 1)
    if size < 1:
        raise UserError(
            f"image size {image_size} is too small for {num_layers} conv layers; "
            f"need at least {2 * (2 * (num_layers - 1) + 1) + 1} pixels"
        )
    return size


def normalise_depth(depth: torch.Tensor, depth_min: float, depth_max: float) -> torch.Tensor:
    """Depth in metres -> [0, 1]: clip to [depth_min, depth_max], then scale linearly."""
    return (depth.clamp(depth_min, depth_max) - depth_min) / (depth_max - depth_min)


def scaled_input(depth: torch.Tensor, spec: EncoderSpec) -> torch.Tensor:
    """Depth in metres as ``spec``'s encoder sees it ([0, 1], block-averaged where it pools), and so what a decoder
    of the same spec rebuilds."""
    x = normalise_depth(depth, spec.depth_min, spec.depth_max)
    return x if spec.input_pooling == 1 else block_average(x, spec.input_pooling)


def block_average(images: torch.Tensor, block: int) -> torch.Tensor:
    """Each ``block`` x ``block`` tile of images [..., H, W] replaced by its mean (the last tiles may be partial),
    at the same size, so the network after it is unchanged."""
    height, width = images.shape[-2:]
    flat = images.reshape(-1, 1, height, width)
    means = F.avg_pool2d(flat, block, ceil_mode=True, count_include_pad=False)
    tiled = means.repeat_interleave(block, -2).repeat_interleave(block, -1)[..., :height, :width]
    return tiled.reshape(images.shape)


def weight_init(module: nn.Module) -> None:
    """Orthogonal init for linear layers, delta-orthogonal for convolutions (SAC+AE)."""
    if isinstance(module, nn.Linear):
        nn.init.orthogonal_(module.weight.data)
        if module.bias is not None:
            module.bias.data.fill_(0.0)
    elif isinstance(module, (nn.Conv2d, nn.ConvTranspose2d)):
        # Delta-orthogonal (Xiao et al. 2018): only the kernel centre is non-zero.
        module.weight.data.fill_(0.0)
        module.bias.data.fill_(0.0)
        mid = module.weight.size(2) // 2
        nn.init.orthogonal_(module.weight.data[:, :, mid, mid], nn.init.calculate_gain("relu"))


class Encoder(nn.Module):
    """Stacked depth frames in metres [B, stack, H, W] -> features in (-1, 1) [B, feature_dim]."""

    rows_alone_exact = True
    """Whether ``forward_conv`` on some rows gives those rows bit for bit as on the whole batch (convolutions do;
    a subclass with linear layers in its conv part, whose kernels depend on the batch size, says False)."""

    def __init__(self, spec: EncoderSpec = EncoderSpec()):
        super().__init__()
        self.spec = spec
        channels, filters = spec.stack, spec.num_filters
        self.convs = nn.ModuleList([nn.Conv2d(channels, filters, 3, stride=2)])
        self.convs.extend(nn.Conv2d(filters, filters, 3, stride=1) for _ in range(spec.num_layers - 1))
        side = spec.conv_output_size
        self.fc = nn.Linear(filters * side * side, spec.feature_dim)
        self.ln = nn.LayerNorm(spec.feature_dim)
        self.apply(weight_init)

    @property
    def feature_dim(self) -> int:
        return self.spec.feature_dim

    def normalise(self, depth: torch.Tensor) -> torch.Tensor:
        return scaled_input(depth, self.spec)

    def forward_conv(self, depth: torch.Tensor) -> torch.Tensor:
        x = self.normalise(depth)
        for conv in self.convs:
            x = torch.relu(conv(x))
        return x.flatten(1)

    def forward(self, depth: torch.Tensor, detach_conv: bool = False, rows: torch.Tensor | None = None) -> torch.Tensor:
        """``detach_conv`` stops gradients at the conv output (the SAC actor's update). ``rows`` (a boolean mask):
        only those rows need features, the others come back as those of a blank conv output. The convs, the costly
        part, run on those rows alone; the linear layer still sees the whole batch, because its kernel depends on the
        batch size, so each wanted row is bit-identical to a pass over all of them."""
        if rows is None or not self.rows_alone_exact:
            h = self.forward_conv(depth)
        else:
            index = rows.nonzero().squeeze(1)  # index_select / index_copy_: several times faster than a mask's
            wanted = self.forward_conv(depth.index_select(0, index))
            h = wanted.new_zeros((depth.shape[0], wanted.shape[1])).index_copy_(0, index, wanted)
        if detach_conv:
            h = h.detach()
        return torch.tanh(self.ln(self.fc(h)))

    def copy_conv_weights_from(self, source: Encoder) -> None:
        """Tie the conv layers to ``source``'s (SAC+AE shares them between actor and critic)."""
        for mine, theirs in zip(self.convs, source.convs):
            mine.weight = theirs.weight
            mine.bias = theirs.bias


class Decoder(nn.Module):
    """Features [B, feature_dim] -> reconstructed normalised depth in [0, 1] scale [B, stack, H, W]."""

    def __init__(self, spec: EncoderSpec = EncoderSpec()):
        super().__init__()
        self.spec = spec
        filters, side = spec.num_filters, spec.conv_output_size
        self.fc = nn.Linear(spec.feature_dim, filters * side * side)
        self.deconvs = nn.ModuleList(
            nn.ConvTranspose2d(filters, filters, 3, stride=1) for _ in range(spec.num_layers - 1)
        )
        before_last = side + 2 * (spec.num_layers - 1)
        # The stride-2 layer gives 2n + 1 pixels; pad one for even image sizes (84, 32, ...).
        output_padding = spec.image_size - (2 * before_last + 1)
        self.deconvs.append(
            nn.ConvTranspose2d(filters, spec.stack, 3, stride=2, output_padding=output_padding)
        )
        self.apply(weight_init)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        side = self.spec.conv_output_size
        x = torch.relu(self.fc(features)).view(-1, self.spec.num_filters, side, side)
        for deconv in self.deconvs[:-1]:
            x = torch.relu(deconv(x))
        return self.deconvs[-1](x)


def mlp(input_dim: int, hidden_dim: int, output_dim: int, hidden_layers: int = 2) -> nn.Sequential:
    layers: list[nn.Module] = []
    width = input_dim
    for _ in range(hidden_layers):
        layers += [nn.Linear(width, hidden_dim), nn.ReLU()]
        width = hidden_dim
    layers.append(nn.Linear(width, output_dim))
    return nn.Sequential(*layers)


GOAL_DIM = 3
VELOCITY_DIM = 3
ACTION_DIM = 3


def policy_input(features: torch.Tensor, goal: torch.Tensor, velocity: torch.Tensor) -> torch.Tensor:
    """The heads' input: [features, body-frame relative goal (3), body-frame velocity (3)]."""
    return torch.cat([features, goal, velocity], dim=-1)


class Actor(nn.Module):
    """Tanh-squashed Gaussian policy on [features, goal, velocity] -> actions in [-1, 1]."""

    def __init__(
        self, feature_dim: int = 50, action_dim: int = ACTION_DIM, hidden_dim: int = 1024,
        log_std_min: float = -10.0, log_std_max: float = 2.0,
    ):
        super().__init__()
        self.log_std_min, self.log_std_max = log_std_min, log_std_max
        self.trunk = mlp(feature_dim + GOAL_DIM + VELOCITY_DIM, hidden_dim, 2 * action_dim)
        self.apply(weight_init)

    def forward(
        self, features: torch.Tensor, goal: torch.Tensor, velocity: torch.Tensor,
        compute_pi: bool = True, compute_log_pi: bool = True,
    ) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor | None, torch.Tensor]:
        """Returns (mean action, sampled action, log-prob of the sample [B, 1], log-std)."""
        mu, log_std = self.gaussian(features, goal, velocity)
        pi = log_pi = None
        if compute_pi or compute_log_pi:
            noise = torch.randn_like(mu)
            pi = mu + noise * log_std.exp()
            if compute_log_pi:
                log_pi = gaussian_log_prob(noise, log_std)
        mu, pi, log_pi = squash(mu, pi, log_pi)
        return mu, pi, log_pi, log_std

    def gaussian(
        self, features: torch.Tensor, goal: torch.Tensor, velocity: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The pre-squash Gaussian (mean, log-std): what DrAC's policy KL compares."""
        mu, log_std = self.trunk(policy_input(features, goal, velocity)).chunk(2, dim=-1)
        # Squash log-std smoothly into [log_std_min, log_std_max] (SAC+AE).
        log_std = torch.tanh(log_std)
        return mu, self.log_std_min + 0.5 * (self.log_std_max - self.log_std_min) * (log_std + 1)


def gaussian_log_prob(noise: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """log N(mu + std * noise; mu, std), summed over action dimensions -> [B, 1]."""
    residual = (-0.5 * noise.pow(2) - log_std).sum(-1, keepdim=True)
    return residual - 0.5 * math.log(2 * math.pi) * noise.size(-1)


def squash(mu: torch.Tensor, pi: torch.Tensor | None, log_pi: torch.Tensor | None):
    """Apply tanh to the mean and the sample, correcting the sample's log-prob for it."""
    mu = torch.tanh(mu)
    if pi is not None:
        pi = torch.tanh(pi)
    if log_pi is not None:
        log_pi = log_pi - torch.log(F.relu(1 - pi.pow(2)) + 1e-6).sum(-1, keepdim=True)
    return mu, pi, log_pi


class Critic(nn.Module):
    """Twin Q-functions on [features, goal, velocity, action] -> (Q1, Q2), each [B, 1]."""

    def __init__(self, feature_dim: int = 50, action_dim: int = ACTION_DIM, hidden_dim: int = 1024):
        super().__init__()
        width = feature_dim + GOAL_DIM + VELOCITY_DIM + action_dim
        self.q1 = mlp(width, hidden_dim, 1)
        self.q2 = mlp(width, hidden_dim, 1)
        self.apply(weight_init)

    def forward(
        self, features: torch.Tensor, goal: torch.Tensor, velocity: torch.Tensor, action: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        x = torch.cat([policy_input(features, goal, velocity), action], dim=-1)
        return self.q1(x), self.q2(x)


# ---------------------------------------------------------------- encoder files


@dataclass(frozen=True)
class EncoderMetadata:
    """What an encoder file records of the run that made it (``crl pretrain`` fills every field).

    Stored as a plain dict of the fields that are set, so a file written by hand or by an older crl,
    with fewer of them, reads with the rest unset.
    """

    crl_version: str | None = None
    objective: str | None = None
    """The pretraining objective (``crl.pretrain.objectives``), or ``random`` for the anchor's fresh weights."""
    config: dict[str, Any] = field(default_factory=dict)
    """The ``PretrainConfig`` it was trained with, as plain data."""
    loss: dict[str, Any] | None = None
    """The ``LossConfig`` in use, its form's weights written in (``resolve_loss``)."""
    global_step: int | None = None
    seed_streams: dict[str, Any] | None = None
    dataset: str | None = None
    variants: list[str] | None = None
    world: str | None = None
    world_id: str | None = None
    factory: str | None = None
    """A researcher's own encoder (``crl.external_encoders``): the factory that builds the module its weights go
    into; None for crl's ``Encoder``."""

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> EncoderMetadata:
        known = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in known and v is not None})

    def to_dict(self) -> dict[str, Any]:
        return {k: v for k, v in dataclasses.asdict(self).items() if v is not None and v != {}}

    def pretraining_loss(self) -> dict[str, Any] | None:
        """The loss as stored: resolved, else as set in the config (a file from before the loss had its own entry)."""
        return self.loss if self.loss is not None else self.config.get("loss")


@dataclass
class EncoderFile:
    """The contents of an exported ``encoder.pt``."""

    spec: EncoderSpec
    encoder: nn.Module
    """crl's ``Encoder``, or a researcher's own module (``metadata.factory``)."""
    decoder: Decoder | None
    metadata: EncoderMetadata


def built_with(state: dict[str, torch.Tensor], build) -> nn.Module:
    """``build()`` on the meta device with ``state`` assigned to it: a loaded network computes no initialisation
    only to overwrite it (the orthogonal init's QR was ~9 % of an evaluation's time, issue 32)."""
    with torch.device("meta"):
        module = build()
    if not isinstance(state, dict):
        raise TypeError(f"{type(module).__name__}'s weights are a {type(state).__name__}, not a state dict")
    module.load_state_dict(state, assign=True)
    if any(t.is_meta for t in (*module.parameters(), *module.buffers())):
        raise ValueError(f"{type(module).__name__} has tensors its stored weights do not give")
    check_finite_weights(module)
    return module


def check_finite_weights(module: nn.Module) -> None:
    """A network with NaN weights would fly as all timeouts, exit 0, with nothing said: a ValueError instead."""
    broken = [name for name, t in module.state_dict().items() if t.is_floating_point() and not torch.isfinite(t).all()]
    if broken:
        raise ValueError(f"{type(module).__name__}'s weights hold NaN or infinite values ({', '.join(broken[:3])})")


@contextlib.contextmanager
def torch_threads(count: int = 1):
    """Run a block on ``count`` torch threads, then restore the caller's setting.

    A policy acts on a few small images between simulator steps: extra threads only contend with
    the simulator and with other workers (an 8-UAV encoder pass on a busy 2-core machine took 55 ms
    on one thread and 595 ms on two). Switching costs no measurable time.
    """
    before = torch.get_num_threads()
    torch.set_num_threads(count)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def cpu_state_dict(module: nn.Module) -> dict[str, torch.Tensor]:
    """A module's weights detached on the CPU, so a saved file loads on any device."""
    return {k: v.detach().cpu() for k, v in module.state_dict().items()}


def save_encoder(
    path: str | Path, encoder: nn.Module, decoder: Decoder | None = None, metadata: EncoderMetadata | None = None,
    spec: EncoderSpec | None = None,
) -> Path:
    """Write the encoder (and optionally its decoder) with its spec and metadata (``crl.artifacts``); ``spec`` for a
    module of a researcher's own, which has none of its own (``metadata.factory`` names it)."""
    if spec is None:
        assert isinstance(encoder, Encoder), "a module of a researcher's own is saved with its spec"
        spec = encoder.spec
    return write_artifact(path, ENCODER_FILE, {
        "spec": spec.to_dict(),
        "encoder": cpu_state_dict(encoder),
        "decoder": None if decoder is None else cpu_state_dict(decoder),
        "metadata": (metadata or EncoderMetadata()).to_dict(),
    })


def read_encoder_file(path: str | Path, map_location: str | torch.device = "cpu") -> EncoderFile:
    """Load everything in an encoder file; a missing or foreign file is a UserError."""
    payload = read_artifact(path, ENCODER_FILE, map_location)
    with holding(path, ENCODER_FILE):
        spec = EncoderSpec.from_dict(payload["spec"])
        metadata = EncoderMetadata.from_dict(payload.get("metadata") or {})
        if metadata.factory:  # a researcher's own module, trained by crl pretrain
            encoder = own_module(metadata.factory, spec, payload["encoder"])
        else:
            encoder = built_with(payload["encoder"], lambda: Encoder(spec))
        decoder = None
        if payload.get("decoder") is not None:
            decoder = built_with(payload["decoder"], lambda: Decoder(spec))
        return EncoderFile(spec, encoder, decoder, metadata)


def own_module(factory: str, spec: EncoderSpec, state: dict[str, torch.Tensor]) -> nn.Module:
    """A researcher's own encoder rebuilt by its factory (without its ``weights`` file: ``state`` is the trained
    one) for depth of ``spec``'s shape."""
    from crl.external_encoders import build

    module = build(factory, spec.stack, spec.image_size, load_weights=False).module
    module.load_state_dict(state)
    check_finite_weights(module)
    return module


def check_spec(found: EncoderSpec, expected: EncoderSpec, where: str = "encoder") -> None:
    """Raise a UserError naming both specs if their input fields differ."""
    mismatched = found.input_mismatches(expected)
    if mismatched:
        raise UserError(
            f"{where} expects {found.describe()} but the observations are {expected.describe()} "
            f"(differs in {', '.join(mismatched)}); pretrain an encoder at the same preset or image settings"
        )


def load_encoder(
    path: str | Path, expected_spec: EncoderSpec | None = None, map_location: str | torch.device = "cpu",
) -> nn.Module:
    """The encoder in ``path``; with ``expected_spec``, its input spec must match it."""
    loaded = read_encoder_file(path, map_location)
    if expected_spec is not None:
        check_spec(loaded.spec, expected_spec, where=f"encoder {str(path)!r}")
    return loaded.encoder
