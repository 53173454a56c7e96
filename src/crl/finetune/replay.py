"""Replay buffers shared by every UAV: latents (frozen encoder) or depth frames (trained encoders).

Both are rings of ``capacity`` transitions filled a batch of UAVs at a time and sampled
uniformly with their own seeded generator, so a resumed run samples what an uninterrupted
one would. ``sample`` returns a dict of float32 tensors:

- always ``goal``, ``velocity``, ``action``, ``reward`` [B, 1], ``not_done`` [B, 1] (0 only where the
  UAV arrived or crashed; a timeout still bootstraps), ``next_goal``, ``next_velocity``;
- ``LatentReplayBuffer``: ``features`` and ``next_features`` [B, d];
- ``ImageReplayBuffer``: ``depth`` and ``next_depth`` [B, stack, H, W] in metres and, when it keeps
  intervention views, ``variants`` [B, V, stack, H, W] (the same instant under V other obstacle shapes).

Frames are kept as uint16 millimetres (depth is clipped to at most 20 m, well inside 65.535 m), a
quarter of float32; the next observation is the current stack shifted by one new frame, so each
transition stores ``stack + 1`` frames rather than two stacks.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import torch

from crl.checksums import verify_checksum
from crl.errors import UserError
from crl.files import atomic_write

MILLIMETRES = 1000.0


def to_millimetres(depth: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(np.asarray(depth, np.float32) * MILLIMETRES), 0, np.iinfo(np.uint16).max).astype(np.uint16)


def to_metres(millimetres: np.ndarray) -> np.ndarray:
    return millimetres.astype(np.float32) / MILLIMETRES


class ReplayBuffer:
    """The ring, the sampling and the state shared by both kinds; subclasses name their arrays."""

    def __init__(self, capacity: int, seed: int = 0):
        self.capacity = int(capacity)
        self.rng = np.random.default_rng(seed)
        self.position = 0
        self.size = 0
        self.arrays: dict[str, np.ndarray] = {}

    def _allocate(self, name: str, shape: tuple[int, ...], dtype) -> None:
        self.arrays[name] = np.zeros((self.capacity,) + tuple(shape), dtype)

    def __len__(self) -> int:
        return self.size

    def _store(self, values: dict[str, np.ndarray]) -> None:
        count = len(next(iter(values.values())))
        if count == 0:
            return
        slots = (self.position + np.arange(count)) % self.capacity
        for name, array in self.arrays.items():
            array[slots] = values[name]
        self.position = int((self.position + count) % self.capacity)
        self.size = int(min(self.size + count, self.capacity))

    def _common(self, goal, velocity, action, reward, terminated, next_goal, next_velocity) -> dict[str, np.ndarray]:
        return {
            "goal": goal, "velocity": velocity, "action": action,
            "reward": np.asarray(reward, np.float32).reshape(-1, 1),
            "not_done": 1.0 - np.asarray(terminated, np.float32).reshape(-1, 1),
            "next_goal": next_goal, "next_velocity": next_velocity,
        }

    def sample_indices(self, batch_size: int) -> np.ndarray:
        if self.size == 0:
            raise ValueError("the replay buffer is empty")
        return self.rng.integers(0, self.size, size=batch_size)

    def _tensors(self, values: dict[str, np.ndarray], device) -> dict[str, torch.Tensor]:
        return {name: torch.as_tensor(value, dtype=torch.float32, device=device) for name, value in values.items()}

    # ---------------------------------------------------------------- state
    def state(self) -> dict:
        """Counters and the sampling generator (small; the contents go through ``save``)."""
        return {"position": self.position, "size": self.size, "rng": self.rng.bit_generator.state}

    def load_state(self, state: dict) -> None:
        self.position, self.size = int(state["position"]), int(state["size"])
        self.rng.bit_generator.state = state["rng"]

    def save(self, path: str | Path) -> Path:
        """Write the filled part of the ring to ``path`` (.npz, written under a temporary name first)."""
        return atomic_write(path, lambda temporary: np.savez(
            temporary, **{name: array[: self.size] for name, array in self.arrays.items()}),
                            suffix=".npz", checksum=True)

    def load(self, path: str | Path) -> None:
        """Fill the ring from ``path``; a missing, damaged or foreign file is a UserError."""
        hint = "resume from an earlier run folder, or start a new run in another --out"
        if not Path(path).is_file():
            raise UserError(f"replay file {str(path)!r} that the checkpoint names is missing; {hint}")
        verify_checksum(path, "replay file", hint)
        try:
            self._load(path)
        except (OSError, ValueError, KeyError, zipfile.BadZipFile) as error:
            raise UserError(f"replay file {str(path)!r} can't be read ({str(error).splitlines()[0]}); {hint}") from None

    def _load(self, path: str | Path) -> None:
        with np.load(path) as stored:
            for name, array in self.arrays.items():
                values = stored[name]
                if values.shape[1:] != array.shape[1:]:
                    raise ValueError(f"replay file {path} holds {name} of shape {values.shape[1:]}, "
                                     f"not {array.shape[1:]}")
                array[: len(values)] = values


class LatentReplayBuffer(ReplayBuffer):
    """Transitions with the frozen encoder's features in place of the images."""

    def __init__(self, capacity: int, feature_dim: int, seed: int = 0):
        super().__init__(capacity, seed)
        for name in ("features", "next_features"):
            self._allocate(name, (feature_dim,), np.float32)
        for name in ("goal", "velocity", "action", "next_goal", "next_velocity"):
            self._allocate(name, (3,), np.float32)
        for name in ("reward", "not_done"):
            self._allocate(name, (1,), np.float32)

    def add(self, features, goal, velocity, action, reward, terminated,
            next_features, next_goal, next_velocity) -> None:
        """Append one transition per row (one row per UAV that was flying)."""
        values = self._common(goal, velocity, action, reward, terminated, next_goal, next_velocity)
        values.update(features=features, next_features=next_features)
        self._store(values)

    def sample(self, batch_size: int, device="cpu") -> dict[str, torch.Tensor]:
        index = self.sample_indices(batch_size)
        return self._tensors({name: array[index] for name, array in self.arrays.items()}, device)


class ImageReplayBuffer(ReplayBuffer):
    """Transitions with depth stacks (uint16 mm) and optionally the same instant under other shapes."""

    def __init__(self, capacity: int, stack: int, image_size: int, num_variants: int = 0, seed: int = 0):
        super().__init__(capacity, seed)
        self.stack, self.num_variants = int(stack), int(num_variants)
        frame = (image_size, image_size)
        self._allocate("depth", (stack,) + frame, np.uint16)
        self._allocate("next_frame", frame, np.uint16)
        if num_variants:
            self._allocate("variants", (num_variants, stack) + frame, np.uint16)
        for name in ("goal", "velocity", "action", "next_goal", "next_velocity"):
            self._allocate(name, (3,), np.float32)
        for name in ("reward", "not_done"):
            self._allocate(name, (1,), np.float32)

    def add(self, depth, goal, velocity, action, reward, terminated, next_depth, next_goal, next_velocity,
            variants=None) -> None:
        """Append one transition per row; ``depth``/``next_depth`` [n, stack, H, W] metres,
        ``variants`` [n, V, stack, H, W]."""
        depth, next_depth = np.asarray(depth), np.asarray(next_depth)
        if self.stack > 1 and not np.array_equal(next_depth[:, :-1], depth[:, 1:]):
            raise ValueError("next_depth must be depth shifted by one frame (a flying UAV's next stack)")
        values = self._common(goal, velocity, action, reward, terminated, next_goal, next_velocity)
        values.update(depth=to_millimetres(depth), next_frame=to_millimetres(next_depth[:, -1]))
        if self.num_variants:
            if variants is None or np.shape(variants)[1] != self.num_variants:
                raise ValueError(f"this buffer keeps {self.num_variants} intervention view(s) per transition")
            values["variants"] = to_millimetres(variants)
        self._store(values)

    def sample(self, batch_size: int, device="cpu") -> dict[str, torch.Tensor]:
        index = self.sample_indices(batch_size)
        depth = self.arrays["depth"][index]
        next_depth = np.concatenate([depth[:, 1:], self.arrays["next_frame"][index][:, None]], axis=1)
        values = {name: self.arrays[name][index] for name in
                  ("goal", "velocity", "action", "reward", "not_done", "next_goal", "next_velocity")}
        values.update(depth=to_metres(depth), next_depth=to_metres(next_depth))
        if self.num_variants:
            values["variants"] = to_metres(self.arrays["variants"][index])
        return self._tensors(values, device)
