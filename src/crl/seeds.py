"""Seeds derived from a key of integers, so that every stream is a function of its key alone.

``derive(seed, episode)`` -> one 32-bit seed; ``count`` gives several (e.g. reset and policy seed).
Collection keys episodes by (seed, k), evaluation by (seed, j, k), finetune by (seed, stream, k).
"""

from __future__ import annotations

import numpy as np


def derive(*key: int, count: int = 1) -> tuple[int, ...]:
    """``count`` seeds from numpy's ``SeedSequence(key)``: independent streams for different keys."""
    return tuple(int(s) for s in np.random.SeedSequence([int(k) for k in key]).generate_state(count))
