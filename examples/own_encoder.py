"""A researcher's own encoder, defined outside crl: a small conv net on depth in metres (docs/extending.md).

    crl probe examples/own_encoder.py:small_cnn data/paired --out runs/probe-own
    crl finetune --encoder examples/own_encoder.py:small_cnn --encoder-mode frozen --out runs/own
    crl evaluate --policy own=runs/own/policy.pt --suite generalisation
    crl reproduce --preset cpu --encoder own=examples/own_encoder.py:small_cnn --out runs/study-own

The factory takes no arguments and returns the module; load weights inside it where it has some.
"""

import torch
from torch import nn


class SmallCNN(nn.Module):
    """[B, stack, H, W] depth in metres -> [B, 32] features; any stack and image size (adaptive pooling)."""

    def __init__(self, stack: int = 4, features: int = 32):
        super().__init__()
        self.stack = stack
        self.net = nn.Sequential(
            nn.Conv2d(stack, 16, 5, stride=2), nn.ReLU(),
            nn.Conv2d(16, 16, 3, stride=2), nn.ReLU(),
            nn.AdaptiveAvgPool2d(4), nn.Flatten(), nn.Linear(16 * 4 * 4, features), nn.Tanh())

    def forward(self, depth: torch.Tensor) -> torch.Tensor:
        return self.net(depth.clamp(0.0, 20.0) / 20.0)


def small_cnn() -> nn.Module:
    torch.manual_seed(0)  # the same initial weights on every call: a frozen random net is reproducible
    return SmallCNN()
