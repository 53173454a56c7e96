"""Seeded depth-sensor corruption models for rain, snow, dust and fog, registered by name.

A model is split in two pure steps: ``sample_noise`` draws the random fields of one instant
(independent of the scene), ``corrupt`` applies them pixel by pixel. Applying the same fields
to every obstacle variant keeps the variants identical wherever the obstacles do not project.
Intensity 0 is the identity for every model.

A new weather is one function decorated with ``@register_weather("name")`` that draws its
fields (``gain``, ``dropout_u``/``dropout_scale``, ``visibility``, ``particles``) from ``rng``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from crl.registry import Registry

NoiseModel = Callable[[np.random.Generator, tuple, float, dict], None]
"""``model(rng, shape, intensity, noise)`` adds its random fields to ``noise`` (which may hold sensor gain)."""


@dataclass(frozen=True)
class Weather:
    name: str
    sample: NoiseModel
    seen: bool = False
    """Whether the paper's training meets this weather (clear and rain); the weather suite labels rows by it."""


WEATHERS: Registry[Weather] = Registry("weather")


def register_weather(name: str, seen: bool = False):
    def add(model: NoiseModel) -> NoiseModel:
        WEATHERS.register(name, Weather(name, model, seen))
        return model

    return add


def seen_weathers() -> tuple[str, ...]:
    return tuple(name for name, w in WEATHERS.items() if w.seen)


def sample_noise(weather: str, intensity: float, sensor_noise: float, shape: tuple[int, ...],
                 rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Random fields for images of ``shape`` ([..., H, W]); empty when nothing is corrupted."""
    model = WEATHERS.get(weather)
    noise: dict[str, np.ndarray] = {}
    if sensor_noise > 0:
        noise["gain"] = 1 + sensor_noise * rng.standard_normal(shape, dtype=np.float32)
    if intensity > 0:
        model.sample(rng, shape, intensity, noise)
    return noise


@register_weather("clear", seen=True)
def clear(rng, shape, intensity, noise) -> None:
    """Nothing but the sensor's own noise."""


@register_weather("rain", seen=True)
def rain(rng, shape, intensity, noise) -> None:
    # Falling drops: short vertical streaks close to the lens.
    noise["particles"] = _streaks(rng, shape, density=0.012 * intensity, length=5, near=0.3, far=3.0)
    noise["gain"] = noise.get("gain", 1) * (1 + 0.01 * intensity * rng.standard_normal(shape, dtype=np.float32))


@register_weather("snow")
def snow(rng, shape, intensity, noise) -> None:
    # Flakes: more, rounder, spread over a larger range of distances.
    noise["particles"] = _blobs(rng, shape, density=0.02 * intensity, near=0.5, far=8.0)


@register_weather("dust")
def dust(rng, shape, intensity, noise) -> None:
    # Grainy returns and range-dependent dropouts (no return reads as the far limit).
    noise["gain"] = noise.get("gain", 1) * (1 + 0.05 * intensity * rng.standard_normal(shape, dtype=np.float32))
    noise["dropout_u"] = rng.random(shape, dtype=np.float32)
    noise["dropout_scale"] = np.float32(0.6 * intensity)


@register_weather("fog")
def fog(rng, shape, intensity, noise) -> None:
    # Backscatter caps the range at a visibility that varies smoothly over the image.
    visibility = 20.0 - 17.0 * intensity
    coarse = rng.standard_normal(shape[:-2] + (6, 6)).astype(np.float32)
    noise["visibility"] = visibility * (1 + 0.1 * _upsample(coarse, shape[-2:]))


def corrupt(depth: np.ndarray, noise: dict[str, np.ndarray], depth_min: float, depth_max: float) -> np.ndarray:
    """Apply the fields of ``sample_noise`` to depth [..., H, W] (metres); broadcasts leading axes."""
    if not noise:
        return depth
    out = depth
    if "gain" in noise:
        out = out * noise["gain"]
    if "dropout_u" in noise:
        out = np.where(noise["dropout_u"] < noise["dropout_scale"] * out / depth_max, depth_max, out)
    if "visibility" in noise:
        out = np.minimum(out, noise["visibility"])
    if "particles" in noise:
        out = np.minimum(out, noise["particles"])
    return np.clip(out, depth_min, depth_max).astype(np.float32)


def _streaks(rng, shape, density: float, length: int, near: float, far: float) -> np.ndarray:
    """Vertical streaks of ``length`` pixels at random near depths; +inf elsewhere."""
    field = np.full(shape, np.inf, dtype=np.float32)
    starts = rng.random(shape) < density
    depths = rng.uniform(near, far, size=shape).astype(np.float32)
    height = shape[-2]
    for offset in range(length):
        shifted = np.zeros_like(starts)
        shifted[..., offset:, :] = starts[..., : height - offset, :]
        shifted_depths = np.full(shape, np.inf, dtype=np.float32)
        shifted_depths[..., offset:, :] = depths[..., : height - offset, :]
        field = np.where(shifted, np.minimum(field, shifted_depths), field)
    return field


def _blobs(rng, shape, density: float, near: float, far: float) -> np.ndarray:
    """2x2 flakes at random depths; nearer flakes cover a 3x3 patch."""
    field = np.full(shape, np.inf, dtype=np.float32)
    centres = rng.random(shape) < density
    depths = rng.uniform(near, far, size=shape).astype(np.float32)
    big = depths < (near + far) / 3
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            grow = centres if (dy >= 0 and dx >= 0) else centres & big
            moved = np.roll(np.where(grow, depths, np.inf), (dy, dx), axis=(-2, -1))
            field = np.minimum(field, moved)
    return field


def _upsample(coarse: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Bilinear upsampling of [..., h, w] to [..., H, W]."""
    h, w = coarse.shape[-2:]
    ys = np.linspace(0, h - 1, size[0])
    xs = np.linspace(0, w - 1, size[1])
    y0 = np.floor(ys).astype(int).clip(0, h - 2)
    x0 = np.floor(xs).astype(int).clip(0, w - 2)
    fy = (ys - y0)[:, None]
    fx = (xs - x0)[None, :]
    a = coarse[..., y0[:, None], x0[None, :]]
    b = coarse[..., y0[:, None], x0[None, :] + 1]
    c = coarse[..., y0[:, None] + 1, x0[None, :]]
    d = coarse[..., y0[:, None] + 1, x0[None, :] + 1]
    return (a * (1 - fx) * (1 - fy) + b * fx * (1 - fy) + c * (1 - fx) * fy + d * fx * fy).astype(np.float32)
