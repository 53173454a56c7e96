"""A finetune run's checkpoint (``checkpoints/last.pt``): everything a resumed run needs to continue exactly.

It holds the loop's ``state_dict`` (``crl.finetune.train.Finetuner``): the agent and its optimizers, the run's
``RunState`` (counters, recent success, validations), every RNG state and the replay buffer's counters; with
``save_replay`` the buffer's contents go beside it (``replay-NNNNN.npz``). This module only reads and writes
those files and checks a resume's settings; the loop owns what is in them.
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass, field
from pathlib import Path

import crl
from crl.artifacts import ArtifactFormat, read_artifact, write_artifact
from crl.checksums import sha256_of, sidecar
from crl.config import RESUME_MAY_CHANGE, FinetuneConfig, differences, to_dict
from crl.errors import UserError
from crl.files import temporaries_of
from crl.finetune.methods import stored_finetune_config
from crl.run_files import CHECKPOINTS_DIR, LAST_PT, run_config_for_resume

CHECKPOINT_FILE = ArtifactFormat("crl-finetune-checkpoint", 1, "finetune checkpoint",
                                 "start a new run in another --out")

@dataclass
class RunState:
    """A finetune run's progress: what its checkpoint keeps (one entry per field) and a resumed run continues from."""

    episode: int = 0
    """Completed training episodes."""
    updates: int = 0
    uav_steps: int = 0
    seconds: float = 0.0
    """Rollout and update time so far, every launch of the run together."""
    recent_success: list[float] = field(default_factory=list)
    """Training success of the last (up to) 10 episodes."""
    evaluations: list[dict] = field(default_factory=list)
    """Each validation's summary row."""

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, stored: dict) -> RunState:
        """The state in a checkpoint's entries (each field's own; the rest of the checkpoint is left)."""
        types = typing.get_type_hints(cls)
        return cls(**{f.name: (typing.get_origin(types[f.name]) or types[f.name])(stored[f.name])
                      for f in dataclasses.fields(cls)})


def checkpoint_path(out: Path) -> Path:
    return Path(out) / CHECKPOINTS_DIR / LAST_PT


def read_checkpoint(path: Path) -> dict:
    return read_artifact(path, CHECKPOINT_FILE)


def _same_file(a, b) -> bool:
    if a is None or b is None:
        return a == b
    return Path(a).expanduser().resolve() == Path(b).expanduser().resolve()


def encoder_digest(encoder: str | None) -> str | None:
    """The sha256 of the encoder file a run trains on (None without one), which a resume compares where the paths
    differ: a relative path in the checkpoint was the first launch's, from its working folder."""
    return sha256_of(encoder) if encoder and Path(encoder).is_file() else None


def check_resumable(cfg: FinetuneConfig, state: dict) -> None:
    """The checkpoint was found in ``cfg.out``, however spelt; other paths compare as the files they name, and the
    encoder also as its bytes."""
    run_config_for_resume(cfg.out)  # as pretrain: a run folder without its settings is not one crl left whole
    stored, current = stored_finetune_config(state["config"]), to_dict(cfg)
    differing = differences(stored, current, RESUME_MAY_CHANGE, FinetuneConfig)
    recorded = state.get("encoder_sha256")
    if recorded is not None:  # the encoder is its bytes: the same path holding another file is another encoder
        if recorded == encoder_digest(current["encoder"]):
            differing.pop("encoder", None)
        elif _same_file(stored.get("encoder"), current["encoder"]):
            raise UserError(f"--resume: the encoder {current['encoder']!r} is not the file the run in {cfg.out!r} "
                            "started with (its sha256 differs: trained again?); start a new run in another --out")
    elif _same_file(stored.get("encoder"), current["encoder"]):  # a checkpoint from before digests were kept
        differing.pop("encoder", None)
    if differing:
        raise UserError(
            f"--resume: the run in {cfg.out!r} was made with other settings ({', '.join(differing)}); "
            "resume it with the same ones, or start a new run in another --out"
        )


def write_checkpoint(out: Path, state: dict, replay=None) -> Path:
    """Write a run's ``state`` (``Finetuner.state_dict``) as ``last.pt``; with ``replay`` (its buffer), the buffer's
    contents beside it. Only the replay file that ``last.pt`` names is kept."""
    folder = Path(out) / CHECKPOINTS_DIR
    folder.mkdir(parents=True, exist_ok=True)
    replay_file = None
    if replay is not None:
        replay_file = f"replay-{state['episode']:05d}.npz"
        replay.save(folder / replay_file)
    path = write_artifact(checkpoint_path(out), CHECKPOINT_FILE, {
        "crl_version": crl.__version__, **state, "replay_file": replay_file,
        "encoder_sha256": encoder_digest(state["config"].get("encoder"))})
    for old in folder.glob("replay-*.npz"):
        if old.name != replay_file:
            old.unlink()
            sidecar(old).unlink(missing_ok=True)
    return path


def read_checkpoint_to_resume(cfg: FinetuneConfig) -> tuple[dict, Path | None]:
    """The state in ``cfg.out``'s last checkpoint, after checking that it was made with the same settings, and its
    replay file (None where the run kept none); what a signal cut short beside them is removed, never read."""
    path = checkpoint_path(Path(cfg.out))
    if not path.is_file():
        raise UserError(f"--resume: {str(cfg.out)!r} holds no checkpoint ({str(path)!r} is missing); "
                        "run without --resume to start")
    state = read_checkpoint(path)
    check_resumable(cfg, state)
    replay = path.parent / state["replay_file"] if state["replay_file"] else None
    written = [path, *([replay] if replay else [])]
    for file in [*written, *map(sidecar, written)]:
        for leftover in temporaries_of(file):  # a write the signal cut short (last.pt.tmp-PID): never read
            leftover.unlink(missing_ok=True)
    return state, replay
