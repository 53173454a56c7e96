"""``crl collect``'s settings."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

from crl.config.checks import MAX_EPISODES, MAX_SEED, MAX_WORKERS, check_ranges, positive
from crl.config.options import Flag
from crl.config.sim import SimConfig
from crl.errors import UserError, check_choice

INTERVENTION_VARIANTS = ("cube", "sphere", "none")
"""The authors' three views of every instant: the flown cube, spheres, and the obstacles moved away."""


@dataclass
class CollectConfig:
    """``crl collect``: roll out a behaviour policy and record paired depth views."""

    section: ClassVar[str] = "collect"

    sim: SimConfig = field(default_factory=SimConfig)
    out: str = field(default="data/paired", metadata={
        "role": "run", "flag": Flag("Dataset folder, e.g. data/NAME (resumed if it exists).")})
    episodes: int = field(default=20, metadata={"range": (1, MAX_EPISODES),
        "role": "resume-safe", "flag": Flag("Episodes to collect (more extends a dataset).")})
    episodes_per_shard: int = field(default=10, metadata={"range": (1, 10_000)})
    workers: int = field(default=1, metadata={
        "range": (1, MAX_WORKERS), "role": "machine", "flag": Flag("Parallel worker processes (or Ray CPUs).")})
    variants: list[str] = field(default_factory=lambda: list(INTERVENTION_VARIANTS), metadata={
        "flag": Flag("Comma list of {variants}; the first is flown.")})
    """Obstacle variants rendered at every instant; the first is the one the UAVs fly with
    (authors: cube, sphere, none)."""
    policy: str = field(default="scripted", metadata={
        "flag": Flag("{policies} (built in; seeker is blind to obstacles) or a policy checkpoint PATH.")})
    """``scripted``, ``seeker`` (goal seeking blind to obstacles), ``random`` or
    a policy checkpoint from ``crl finetune``."""
    backend: str = field(default="process", metadata={"role": "machine", "flag": Flag()})
    """``process`` (local worker processes) or ``ray`` (the same shard tasks on a Ray cluster)."""
    ray_address: str | None = field(default=None, metadata={"role": "machine", "flag": Flag()})
    """Ray cluster address; unset means ``RAY_ADDRESS`` from the environment, else a local Ray."""
    compression: str = field(default="gzip", metadata={"flag": Flag()})
    """Depth compression: gzip (+shuffle), lzf, zstd (Blosc, needs hdf5plugin) or none; see docs/dataset.md."""
    seed: int = field(default=0, metadata={"range": (0, MAX_SEED), "role": "arm", "flag": Flag()})
    """Base seed: episode k is seeded from (seed, k) alone."""
    overwrite: bool = field(default=False, metadata={"role": "run", "flag": Flag()})
    """Delete a dataset already in ``out`` and start over (else a rerun resumes it)."""

    def validate(self) -> None:
        positive("episodes", self.episodes, "at least 1 episode")
        positive("episodes_per_shard", self.episodes_per_shard, "at least 1 episode per shard")
        positive("workers", self.workers, "at least 1 worker")
        if not self.variants:
            raise UserError("variants is empty; give at least one, e.g. cube,sphere")
        if len(set(self.variants)) != len(self.variants):
            raise UserError(f"variants {','.join(self.variants)} repeat a name; give each once")
        if self.variants[0] == "none":
            raise UserError("first variant 'none' is the one the UAVs fly with, and has no obstacles; "
                            "put a shape first, e.g. cube,none")
        check_choice("backend", self.backend, ("process", "ray"))
        if self.seed < 0:
            raise UserError(f"seed {self.seed} is not valid; need an integer >= 0")
        # The manifest lists every episode's seeds, and the run plans every shard up front.
        check_ranges("", self)  # each field's own range (its metadata)
