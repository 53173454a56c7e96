"""A finetune run's checkpoint (``checkpoints/last.pt``): everything a resumed run needs to continue exactly.

It holds the agent and its optimizers, the counters, every RNG state and the replay buffer's
counters; with ``save_replay`` the buffer's contents go beside it (``replay-NNNNN.npz``).
"""

from __future__ import annotations

from pathlib import Path

import torch

import crl
from crl.artifacts import ArtifactFormat, read_artifact, write_artifact
from crl.checksums import sidecar
from crl.config import FinetuneConfig, to_dict
from crl.errors import UserError
from crl.finetune.methods import stored_finetune_config
from crl.run_files import CHECKPOINTS_DIR, LAST_PT, run_config_for_resume

CHECKPOINT_FILE = ArtifactFormat("crl-finetune-checkpoint", 1, "finetune checkpoint",
                                 "start a new run in another --out")

RESUME_MAY_CHANGE = ("episodes", "resume", "device", "torch_threads", "checkpoint_every", "save_replay", "eval_every",
                     "eval_episodes")
"""Settings a resumed run may change; anything else must match the checkpoint."""


def checkpoint_path(out: Path) -> Path:
    return Path(out) / CHECKPOINTS_DIR / LAST_PT


def read_checkpoint(path: Path) -> dict:
    return read_artifact(path, CHECKPOINT_FILE)


def _same_file(a, b) -> bool:
    if a is None or b is None:
        return a == b
    return Path(a).expanduser().resolve() == Path(b).expanduser().resolve()


def check_resumable(cfg: FinetuneConfig, state: dict) -> None:
    """The checkpoint was found in ``cfg.out``, however spelt; other paths compare as the files they name."""
    run_config_for_resume(cfg.out)  # as pretrain: a run folder without its settings is not one crl left whole
    stored, current = stored_finetune_config(state["config"]), to_dict(cfg)
    same = {key: stored.get(key) == current[key] for key in current}
    same["out"] = True
    same["encoder"] = _same_file(stored.get("encoder"), current["encoder"])
    differing = [key for key in current if key not in RESUME_MAY_CHANGE and not same[key]]
    if differing:
        raise UserError(
            f"--resume: the run in {cfg.out!r} was made with other settings ({', '.join(differing)}); "
            "resume it with the same ones, or start a new run in another --out"
        )


def write_checkpoint(runner) -> Path:
    """Write ``runner``'s (a ``Finetuner``) state; only the replay file that ``last.pt`` names is kept."""
    folder = runner.out / CHECKPOINTS_DIR
    folder.mkdir(parents=True, exist_ok=True)
    replay_file = None
    if runner.cfg.save_replay:
        replay_file = f"replay-{runner.episode:05d}.npz"
        runner.buffer.save(folder / replay_file)
    state = {
        "crl_version": crl.__version__,
        "config": to_dict(runner.cfg), "spec": runner.agent.spec.to_dict(),
        "agent": runner.agent.training_state(),
        "episode": runner.episode, "updates": runner.updates, "uav_steps": runner.uav_steps,
        "seconds": runner.seconds, "recent_success": list(runner.recent_success),
        "evaluations": list(runner.evaluations),
        "rng": {"torch": torch.get_rng_state(), "random_actions": runner.random_actions.bit_generator.state,
                "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else []},
        "buffer": runner.buffer.state(), "replay_file": replay_file,
    }
    path = write_artifact(checkpoint_path(runner.out), CHECKPOINT_FILE, state)
    for old in folder.glob("replay-*.npz"):
        if old.name != replay_file:
            old.unlink()
            sidecar(old).unlink(missing_ok=True)
    return path


def restore_checkpoint(runner) -> None:
    """Load ``runner``'s last checkpoint after checking that it was made with the same settings."""
    path = checkpoint_path(runner.out)
    if not path.is_file():
        raise UserError(f"--resume: {str(runner.out)!r} holds no checkpoint ({str(path)!r} is missing); "
                        "run without --resume to start")
    state = read_checkpoint(path)
    check_resumable(runner.cfg, state)
    runner.agent.load_training_state(state["agent"])
    runner.episode, runner.updates = int(state["episode"]), int(state["updates"])
    runner.uav_steps, runner.seconds = int(state["uav_steps"]), float(state["seconds"])
    runner.recent_success = list(state["recent_success"])
    runner.evaluations = list(state["evaluations"])
    torch.set_rng_state(state["rng"]["torch"])
    if state["rng"]["cuda"] and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["rng"]["cuda"])
    runner.random_actions.bit_generator.state = state["rng"]["random_actions"]
    runner.buffer.load_state(state["buffer"])
    if state["replay_file"]:
        runner.buffer.load(path.parent / state["replay_file"])
        runner.resume_note = f"resumed from episode {runner.episode} with its replay buffer (continues exactly)"
    else:  # no replay kept: refill from scratch, sampling still seeded
        runner.buffer.position = runner.buffer.size = 0
        runner.resume_note = (f"resumed from episode {runner.episode} without its replay buffer (save_replay was off): "
                              "the buffer refills from new episodes, so the run differs from an uninterrupted one")
