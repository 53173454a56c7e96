"""Bridges to other RL libraries (extra ``crl[rl]``): ``crl.integrations.sb3`` for Stable-Baselines3."""

from pathlib import Path

SB3_PREFIX = "sb3:"
"""A policy source ``sb3:PATH`` names a Stable-Baselines3 model zip (``crl evaluate``, ``crl collect``)."""
SB3_TRUSTED_PREFIX = "sb3-trusted:"
"""``sb3-trusted:PATH``: the same, its pickled entries unpickled by SB3 (they can run code): for a file you trust
that holds classes of your own (a custom features extractor)."""


def sb3_source(name: str) -> tuple[Path, bool] | None:
    """``(PATH, trusted)`` of an SB3 policy source, else None."""
    for prefix, trusted in ((SB3_TRUSTED_PREFIX, True), (SB3_PREFIX, False)):
        if name.startswith(prefix):
            return Path(name.removeprefix(prefix)), trusted
    return None
