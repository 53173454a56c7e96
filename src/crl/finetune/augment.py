"""Depth-image augmentations for the +AutoAugment and +DrAC baselines (paper table 7).

AutoAugment (Cubuk et al.) draws, per sample, one sub-policy of two operations, each applied
with its own probability and magnitude. Its colour operations (brightness, contrast,
solarize, posterize, equalize, invert) would change what a depth value means, a distance in
metres, so only operations that keep depth meaningful are used:

- ``shift``: translate by up to ``max_shift`` of the side, edges repeated (DrQ's pad-and-crop);
- ``zoom``: crop up to ``max_zoom`` of the side away and resize back (nearer-looking view);
- ``rotate``: roll the camera by up to ``max_rotation_deg`` degrees, edges repeated;
- ``cutout``: a rectangle of up to ``max_cutout`` of the side reads ``depth_max`` (no return);
- ``noise``: multiplicative Gaussian noise of up to ``max_noise`` std (a noisier sensor).

Left out: flips (a left-right flip also flips the yaw command the image asks for), shears and
large rotations (the ground would no longer be below), and every colour operation above.
Every operation keeps the shape, the dtype and the valid range [depth_min, depth_max], and
transforms all frames of a stack alike, so the stack still shows one motion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch.nn import functional as F

OPERATIONS = ("shift", "zoom", "rotate", "cutout", "noise")

SUB_POLICIES: tuple[tuple[tuple[str, float, float], tuple[str, float, float]], ...] = (
    # ((operation, probability, magnitude in [0, 1]), (operation, probability, magnitude))
    (("shift", 0.8, 0.6), ("noise", 0.4, 0.5)),
    (("zoom", 0.6, 0.5), ("shift", 0.6, 0.4)),
    (("rotate", 0.6, 0.6), ("cutout", 0.4, 0.5)),
    (("cutout", 0.8, 0.7), ("shift", 0.4, 0.8)),
    (("noise", 0.8, 0.6), ("rotate", 0.4, 0.4)),
    (("shift", 0.6, 1.0), ("zoom", 0.4, 0.3)),
    (("rotate", 0.8, 0.3), ("noise", 0.6, 0.3)),
    (("zoom", 0.8, 0.8), ("cutout", 0.6, 0.4)),
)
"""Our depth sub-policies in AutoAugment's form (hand-set, not searched: the search itself is
the expensive part of AutoAugment and is not what table 7 compares)."""


@dataclass(frozen=True)
class AugmentLimits:
    """What magnitude 1 means for each operation."""

    max_shift: float = 0.08
    max_zoom: float = 0.16
    max_rotation_deg: float = 5.0
    max_cutout: float = 0.3
    max_noise: float = 0.05


def _affine(depth: torch.Tensor, theta: torch.Tensor) -> torch.Tensor:
    """Resample [B, S, H, W] with per-sample affine matrices [B, 2, 3]; edges repeat."""
    grid = F.affine_grid(theta, list(depth.shape), align_corners=False)
    return F.grid_sample(depth, grid, mode="bilinear", padding_mode="border", align_corners=False)


def shift(depth, magnitude, generator, limits: AugmentLimits = AugmentLimits()):
    size = depth.shape[0]
    offsets = (torch.rand(size, 2, generator=generator, device=depth.device) * 2 - 1)
    offsets = offsets * (2 * limits.max_shift) * magnitude[:, None]  # grid units: 2 = the whole side
    theta = torch.zeros(size, 2, 3, device=depth.device)
    theta[:, 0, 0] = theta[:, 1, 1] = 1.0
    theta[:, :, 2] = offsets
    return _affine(depth, theta)


def zoom(depth, magnitude, generator, limits: AugmentLimits = AugmentLimits()):
    size = depth.shape[0]
    scale = 1.0 - limits.max_zoom * magnitude * torch.rand(size, generator=generator, device=depth.device)
    room = 1.0 - scale  # the crop may sit anywhere inside the image
    centre = (torch.rand(size, 2, generator=generator, device=depth.device) * 2 - 1) * room[:, None]
    theta = torch.zeros(size, 2, 3, device=depth.device)
    theta[:, 0, 0] = theta[:, 1, 1] = scale
    theta[:, :, 2] = centre
    return _affine(depth, theta)


def rotate(depth, magnitude, generator, limits: AugmentLimits = AugmentLimits()):
    size = depth.shape[0]
    angle = (torch.rand(size, generator=generator, device=depth.device) * 2 - 1)
    angle = angle * math.radians(limits.max_rotation_deg) * magnitude
    cos, sin = torch.cos(angle), torch.sin(angle)
    theta = torch.zeros(size, 2, 3, device=depth.device)
    theta[:, 0, 0], theta[:, 0, 1], theta[:, 1, 0], theta[:, 1, 1] = cos, -sin, sin, cos
    return _affine(depth, theta)


def cutout(depth, magnitude, generator, depth_max: float, limits: AugmentLimits = AugmentLimits()):
    size, _, height, width = depth.shape
    device = depth.device
    side = (limits.max_cutout * magnitude * torch.rand(size, generator=generator, device=device))
    half_h, half_w = side * height / 2, side * width / 2
    centre_y = torch.rand(size, generator=generator, device=device) * height
    centre_x = torch.rand(size, generator=generator, device=device) * width
    rows = torch.arange(height, device=device, dtype=torch.float32)[None, :, None] + 0.5
    cols = torch.arange(width, device=device, dtype=torch.float32)[None, None, :] + 0.5
    inside = ((rows - centre_y[:, None, None]).abs() < half_h[:, None, None]) & \
             ((cols - centre_x[:, None, None]).abs() < half_w[:, None, None])
    return torch.where(inside[:, None], torch.full_like(depth, depth_max), depth)


def noise(depth, magnitude, generator, limits: AugmentLimits = AugmentLimits()):
    std = limits.max_noise * magnitude
    factor = 1.0 + std[:, None, None, None] * torch.randn(depth.shape, generator=generator, device=depth.device)
    return depth * factor


def augment(depth: torch.Tensor, generator: torch.Generator, depth_min: float, depth_max: float,
            limits: AugmentLimits = AugmentLimits(), sub_policies=SUB_POLICIES) -> torch.Tensor:
    """Depth stacks [B, S, H, W] in metres -> the same under one random sub-policy per sample.

    Seeded by ``generator`` (which must live on ``depth``'s device); the result is clipped to
    [depth_min, depth_max] and keeps the input's shape and dtype.
    """
    size, device = depth.shape[0], depth.device
    chosen = torch.randint(len(sub_policies), (size,), generator=generator, device=device)
    out = depth.float()
    for slot in range(2):
        names = [policy[slot][0] for policy in sub_policies]
        probability = torch.tensor([policy[slot][1] for policy in sub_policies], device=device)[chosen]
        magnitude = torch.tensor([policy[slot][2] for policy in sub_policies], device=device)[chosen]
        fires = torch.rand(size, generator=generator, device=device) < probability
        for name in OPERATIONS:
            which = fires & torch.tensor([n == name for n in names], device=device)[chosen]
            if not which.any():
                continue
            index = which.nonzero().squeeze(1)
            part, level = out[index], magnitude[index]
            if name == "cutout":
                changed = cutout(part, level, generator, depth_max, limits)
            else:
                changed = {"shift": shift, "zoom": zoom, "rotate": rotate, "noise": noise}[name](
                    part, level, generator, limits)
            out = out.index_copy(0, index, changed)
    return out.clamp(depth_min, depth_max).to(depth.dtype)
