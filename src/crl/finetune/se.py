"""The +SE baseline's encoder: squeeze-and-excitation blocks (Hu et al.) after each conv layer.

Each block pools its feature map to one value per channel, passes it through a two-layer
bottleneck (32 -> 32 / reduction -> 32) and rescales the channels by the sigmoid of the
result. The blocks are part of the conv trunk: the actor's encoder shares them with the
critic's like the conv layers, and the actor's update never changes them (``detach_conv``).
"""

from __future__ import annotations

import torch
from torch import nn

from crl.nets import Encoder, EncoderSpec, weight_init


class SqueezeExcitation(nn.Module):
    def __init__(self, channels: int, reduction: int = 8):
        super().__init__()
        hidden = max(1, channels // reduction)
        self.squeeze = nn.Linear(channels, hidden)
        self.excite = nn.Linear(hidden, channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        weights = torch.sigmoid(self.excite(torch.relu(self.squeeze(x.mean(dim=(2, 3))))))
        return x * weights[:, :, None, None]


class SEEncoder(Encoder):
    """``crl.nets.Encoder`` with a squeeze-excitation block after every conv + ReLU."""

    rows_alone_exact = False  # the excitations' linear layers

    def __init__(self, spec: EncoderSpec = EncoderSpec(), reduction: int = 8):
        super().__init__(spec)
        self.reduction = reduction
        self.excitations = nn.ModuleList(SqueezeExcitation(spec.num_filters, reduction) for _ in self.convs)
        self.excitations.apply(weight_init)

    def forward_conv(self, depth: torch.Tensor) -> torch.Tensor:
        x = self.normalise(depth)
        for conv, excitation in zip(self.convs, self.excitations):
            x = excitation(torch.relu(conv(x)))
        return x.flatten(1)

    def copy_conv_weights_from(self, source: SEEncoder) -> None:
        super().copy_conv_weights_from(source)
        for mine, theirs in zip(self.excitations, source.excitations):
            for name in ("squeeze", "excite"):
                getattr(mine, name).weight = getattr(theirs, name).weight
                getattr(mine, name).bias = getattr(theirs, name).bias
