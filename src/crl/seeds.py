"""Every seed stream of the toolkit, in one place, each salted with its own constant.

A stream maps (its salt, a user seed, indices) through numpy's ``SeedSequence`` to 63-bit
integers. Different salts make the streams independent: no training scene can be a
validation or test scene, whatever seeds the user picks (before the salts, finetune seed 0's
training episodes were evaluation seed 0's test episodes). 63 bits keep a chance collision
between two streams' layouts negligible (~1e-11 for 10^4 layouts each) and fit int64 columns.

| stream         | salt       | indices                       | what it seeds                                     |
| -------------- | ---------- | ----------------------------- | ------------------------------------------------- |
| ``collect``    | 0x636f6c6c | (seed, episode)               | collection episode: (reset seed, behaviour policy)|
| ``pretrain``   | 0x70726574 | (seed,)                       | pretraining: weights, batch order, split, probes  |
| ``train``      | 0x74726169 | (seed, episode)               | finetune training episode: reset seed (the scene) |
| ``warmup``     | 0x7761726d | (seed,)                       | finetune warm-up: uniform random actions          |
| ``replay``     | 0x7265706c | (seed,)                       | finetune replay sampling                          |
| ``init``       | 0x696e6974 | (seed,)                       | finetune: torch (weights, SAC's action noise)     |
| ``augment``    | 0x6175676d | (seed,)                       | finetune image augmentation (autoaugment, drac)   |
| ``validation`` | 0x76616c69 | (seed, episode)               | finetune validation episode: reset seed           |
| ``test``       | 0x74657374 | (seed, evaluation seed, ep.)  | ``crl evaluate`` episode: (reset seed, policy)    |

A scene (the layout of starts, goals and obstacles) is a function of its reset seed alone
(``MultiUAVEnv.reset``), so disjoint reset seeds are disjoint layouts.
"""

from __future__ import annotations

import numpy as np

SALTS: dict[str, int] = {
    "collect": 0x636F6C6C,  # "coll"
    "pretrain": 0x70726574,  # "pret"
    "train": 0x74726169,  # "trai"
    "warmup": 0x7761726D,  # "warm"
    "replay": 0x7265706C,  # "repl"
    "init": 0x696E6974,  # "init"
    "augment": 0x6175676D,  # "augm"
    "validation": 0x76616C69,  # "vali"
    "test": 0x74657374,  # "test"
}
"""One constant per stream; never change one (every recorded artifact would stop matching)."""

MASK = (1 << 63) - 1


def stream(name: str, *indices: int, count: int = 1) -> list[int]:
    """``count`` 63-bit seeds of stream ``name`` at ``indices`` (a user seed, then episode indices)."""
    if name not in SALTS:
        raise KeyError(f"unknown seed stream {name!r}; known: {', '.join(SALTS)}")
    state = np.random.SeedSequence([SALTS[name], *(int(i) for i in indices)]).generate_state(count, np.uint64)
    return [int(s) & MASK for s in state]


def seed_of(name: str, seed: int) -> int:
    """The one seed a whole stage draws from (pretrain, warm-up actions, replay, torch init)."""
    return stream(name, seed)[0] & 0xFFFFFFFF  # 32 bits: what torch.manual_seed and Lightning take everywhere


def collect_episode(seed: int, episode: int) -> tuple[int, int]:
    """(reset seed, behaviour-policy seed) of collection episode ``episode``."""
    reset_seed, policy_seed = stream("collect", seed, episode, count=2)
    return reset_seed, policy_seed


def training_episode(seed: int, episode: int) -> int:
    """Reset seed of finetune training episode ``episode`` (0-based) of finetune seed ``seed``."""
    return stream("train", seed, episode)[0]


def validation_episode(seed: int, episode: int) -> int:
    """Reset seed of the ``episode``-th validation episode (the same ones at every validation)."""
    return stream("validation", seed, episode)[0]


def evaluation_episode(seed: int, eval_seed: int, episode: int) -> tuple[int, int]:
    """(reset seed, policy seed) of test episode ``episode`` of evaluation seed ``eval_seed``."""
    reset_seed, policy_seed = stream("test", seed, eval_seed, episode, count=2)
    return reset_seed, policy_seed


RULES = {
    "collect": "episode k: SeedSequence([SALTS['collect'], seed, k]) -> (reset seed, policy seed)",
    "pretrain": "SeedSequence([SALTS['pretrain'], seed]) -> Lightning seed_everything",
    "train": "training episode k: SeedSequence([SALTS['train'], seed, k]) -> reset seed",
    "warmup": "SeedSequence([SALTS['warmup'], seed]) -> warm-up action generator",
    "replay": "SeedSequence([SALTS['replay'], seed]) -> replay sampling generator",
    "init": "SeedSequence([SALTS['init'], seed]) -> torch.manual_seed",
    "augment": "SeedSequence([SALTS['augment'], seed]) -> augmentation generator",
    "validation": "validation episode k: SeedSequence([SALTS['validation'], seed, k]) -> reset seed",
    "test": "episode k of evaluation seed j: SeedSequence([SALTS['test'], seed, j, k]) -> (reset seed, policy seed)",
}
"""How each stream turns a user seed into numbers (``crl.seeds``), as artifacts record it."""


def record(names: list[str] | tuple[str, ...], seed: int) -> dict:
    """What an artifact stores about the streams it drew from: the user seed, each salt and rule."""
    return {"seed": int(seed), "module": "crl.seeds",
            "streams": {name: {"salt": SALTS[name], "rule": RULES[name]} for name in names}}
