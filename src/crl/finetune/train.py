"""``finetune(cfg)``: online SAC for every UAV on one shared policy, episode by episode.

Centralised training, decentralised execution: each UAV acts with the shared policy on its
own observation, every flying UAV's transition goes into one replay buffer, and after each
episode the agent makes ``updates_per_episode`` updates on batches from it.

The run folder holds ``config.yaml``, ``metrics.csv`` (one row per episode: return, success,
collisions and every loss), ``evaluations.csv`` (greedy policy on held-out seeds),
``tensorboard/``, ``checkpoints/last.pt`` (agent, optimizers, counters, RNG states; with
``save_replay`` also the replay buffer beside it), ``policy.pt`` (what ``crl evaluate`` and
``crl collect --policy`` fly) and ``learning_curve.png``.

Episode k flies the scene seeded from (seed, k) alone; together with the saved RNG states and
replay this makes a resumed run continue exactly as an uninterrupted one would.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

import crl
from crl.checksums import sidecar
from crl.config import FinetuneConfig, dump_yaml, to_dict, validate
from crl.errors import UserError, disk_full_is_user_error
from crl.finetune.agent import LossNotFinite, SACAgent
from crl.finetune.policy import read_torch_file, save_policy
from crl.finetune.replay import ImageReplayBuffer, LatentReplayBuffer
from crl.locks import folder_lock
from crl.nets import EncoderSpec, atomic_torch_save, check_spec, read_encoder_file, torch_threads
from crl.sim import MultiUAVEnv
from crl.sim.world import CRASHES

CHECKPOINT_FORMAT = "crl-finetune-checkpoint"
CHECKPOINT_FORMAT_VERSION = 1
CHECKPOINTS = "checkpoints"
LAST = "last.pt"
POLICY_FILE = "policy.pt"
METRICS_FILE = "metrics.csv"
EVALUATIONS_FILE = "evaluations.csv"
CURVE_FILE = "learning_curve.png"

LOSS_COLUMNS = ("critic", "q", "actor", "alpha_loss", "alpha", "entropy", "representation", "rec", "latent",
                "inv", "decor", "drac_critic", "drac_actor")
METRIC_COLUMNS = ("episode", "uav_steps", "updates", "seconds", "return", "success_rate", "collision_rate",
                  "timeout_rate", "episode_steps", "random_actions", "uav_steps_per_s", "updates_per_s") + LOSS_COLUMNS
EVALUATION_COLUMNS = ("episode", "success_rate", "collision_rate", "timeout_rate", "return", "episodes")

RESUME_MAY_CHANGE = ("episodes", "resume", "device", "torch_threads", "checkpoint_every", "save_replay", "eval_every",
                     "eval_episodes", "out")
"""Settings a resumed run may change; anything else must match the checkpoint."""


@dataclass
class FinetuneResult:
    out: Path
    policy_path: Path
    checkpoint_path: Path
    episodes: int
    updates: int
    uav_steps: int
    seconds: float
    train_success_rate: float
    """Mean training-episode success over the last (up to) 10 episodes."""
    evaluations: list[dict] = field(default_factory=list)
    resumed_from_episode: int | None = None
    resume_note: str | None = None
    """How it resumed: from which episode, and with or without its replay buffer."""

    def summary(self) -> str:
        text = (f"{self.out}: {self.episodes} episodes, {self.updates} updates, {self.uav_steps} UAV-steps in "
                f"{self.seconds:.0f} s; training success (last 10 episodes) {100 * self.train_success_rate:.1f}%")
        if self.evaluations:
            last = self.evaluations[-1]
            text += (f"; greedy evaluation after episode {last['episode']}: success {100 * last['success_rate']:.1f}%, "
                     f"collisions {100 * last['collision_rate']:.1f}%")
        return text + f"; policy {self.policy_path}"


@dataclass
class EpisodeStats:
    returns: np.ndarray
    outcomes: list[str]
    steps: int
    uav_steps: int

    @property
    def success_rate(self) -> float:
        return float(np.mean([o == "arrived" for o in self.outcomes]))

    @property
    def collision_rate(self) -> float:
        return float(np.mean([o in CRASHES for o in self.outcomes]))

    @property
    def timeout_rate(self) -> float:
        return float(np.mean([o == "timeout" for o in self.outcomes]))


def episode_seed(seed: int, episode: int, stream: int = 0) -> int:
    """Scene seed of training (stream 0) or evaluation (stream 1) episode ``episode``: a function of these alone."""
    return int(np.random.SeedSequence([seed, stream, episode]).generate_state(1)[0])


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise UserError(f"device {name!r} was asked for but this machine has no CUDA device; use --device cpu")
    return torch.device(name)


def load_pretrained(cfg: FinetuneConfig):
    """(spec, encoder, decoder, metadata) for the run: the pretrained file's, checked against the sim, or a fresh spec."""
    expected = EncoderSpec.from_sim(cfg.sim, feature_dim=cfg.feature_dim)
    if not cfg.encoder:
        return expected, None, None, {}
    loaded = read_encoder_file(cfg.encoder)
    check_spec(loaded.spec, expected, where=f"encoder {cfg.encoder!r}")
    return loaded.spec, loaded.encoder, loaded.decoder, loaded.metadata


def resolve(cfg: FinetuneConfig, encoder_metadata: dict) -> FinetuneConfig:
    """The config with every default that depends on something else filled in, as checkpoints record it."""
    objective = cfg.online_objective
    if cfg.mode_name == "online-crl" and objective is None:
        objective = encoder_metadata.get("objective", "crl")
        cfg.check_variants(objective)
    return dataclasses.replace(cfg, encoder_mode=cfg.mode_name, method=cfg.method_name, online_objective=objective)


# ---------------------------------------------------------------- rollouts


class Rollout:
    """Flies one env with the agent and fills the replay buffer; the only place env and agent meet."""

    def __init__(self, env: MultiUAVEnv, agent: SACAgent, buffer, other_variants: list[str], device: torch.device):
        self.env, self.agent, self.buffer = env, agent, buffer
        self.other_variants, self.device = other_variants, device

    def _tensor(self, array: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(array, dtype=torch.float32, device=self.device)

    def _features(self, depth: np.ndarray) -> torch.Tensor:
        return self.agent.encode(self._tensor(depth))

    def _actions(self, obs: dict, features: torch.Tensor, sample: bool) -> np.ndarray:
        actions = self.agent.act_on_features(features, self._tensor(obs["goal"]), self._tensor(obs["velocity"]), sample)
        return actions.cpu().numpy().astype(np.float32)

    def _variant_frames(self) -> np.ndarray:
        """This instant under every other variant, [N, V, H, W]."""
        return self.env.render_variants(self.other_variants).transpose(1, 0, 2, 3)

    def run(self, seed: int, random_actions: np.random.Generator | None = None, learn: bool = True) -> EpisodeStats:
        """One episode. ``random_actions``: act uniformly at random with it (warm-up). ``learn``: store transitions
        and sample actions from the policy; else act with the policy's mean and store nothing (evaluation)."""
        env, buffer = self.env, self.buffer
        obs = env.reset(seed=seed)
        features = self._features(obs["depth"])
        n = env.num_uavs
        keep_variants = learn and bool(self.other_variants)
        if keep_variants:
            variants = np.repeat(self._variant_frames()[:, :, None], env.config.stack, axis=2)  # [N, V, S, H, W]
        returns = np.zeros(n)
        uav_steps = 0
        info = {"outcome": list(env.outcomes)}
        while env.active.any():
            flying = env.active.copy()
            if random_actions is not None:
                actions = random_actions.uniform(-1.0, 1.0, size=(n, 3)).astype(np.float32)
            else:
                actions = self._actions(obs, features, sample=learn)
            next_obs, reward, terminated, truncated, info = env.step(actions)
            next_features = features.clone()
            next_features[torch.as_tensor(flying, device=self.device)] = self._features(next_obs["depth"][flying])
            returns += reward
            uav_steps += int(flying.sum())
            if learn:
                rows = np.flatnonzero(flying)
                common = dict(goal=obs["goal"][rows], velocity=obs["velocity"][rows], action=actions[rows],
                              reward=reward[rows], terminated=terminated[rows], next_goal=next_obs["goal"][rows],
                              next_velocity=next_obs["velocity"][rows])
                if self.agent.uses_images:
                    extra = {"variants": variants[rows]} if keep_variants else {}
                    buffer.add(depth=obs["depth"][rows], next_depth=next_obs["depth"][rows], **common, **extra)
                else:
                    buffer.add(features=features[rows].cpu().numpy(), next_features=next_features[rows].cpu().numpy(),
                               **common)
                if keep_variants:
                    frames = self._variant_frames()
                    variants[flying] = np.concatenate([variants[flying, :, 1:], frames[flying][:, :, None]], axis=2)
            obs, features = next_obs, next_features
        return EpisodeStats(returns, list(info["outcome"]), env.step_count, uav_steps)


# ---------------------------------------------------------------- logs


class RunLog:
    """metrics.csv, evaluations.csv and TensorBoard; a resumed run drops rows after its checkpoint."""

    def __init__(self, out: Path, resume_episode: int | None):
        from torch.utils.tensorboard import SummaryWriter

        self.metrics_path, self.evaluations_path = out / METRICS_FILE, out / EVALUATIONS_FILE
        for path, columns in ((self.metrics_path, METRIC_COLUMNS), (self.evaluations_path, EVALUATION_COLUMNS)):
            kept = []
            if resume_episode is not None and path.exists():
                with path.open(newline="") as handle:
                    kept = [row for row in csv.DictReader(handle) if int(row["episode"]) <= resume_episode]
            with path.open("w", newline="") as handle:
                writer = csv.DictWriter(handle, fieldnames=columns)
                writer.writeheader()
                writer.writerows(kept)
        purge = None if resume_episode is None else resume_episode + 1
        self.tensorboard = SummaryWriter(str(out / "tensorboard"), purge_step=purge)

    def _append(self, path: Path, columns, row: dict) -> None:
        with path.open("a", newline="") as handle:
            csv.DictWriter(handle, fieldnames=columns).writerow({k: row.get(k, "") for k in columns})

    def episode(self, row: dict) -> None:
        self._append(self.metrics_path, METRIC_COLUMNS, row)
        step = int(row["episode"])
        for key in ("return", "success_rate", "collision_rate", "timeout_rate", "episode_steps", "uav_steps_per_s",
                    "updates_per_s"):
            self.tensorboard.add_scalar(f"train/{key}", row[key], step)
        for key in LOSS_COLUMNS:
            if row.get(key, "") != "":
                self.tensorboard.add_scalar(f"loss/{key}", row[key], step)

    def evaluation(self, row: dict) -> None:
        self._append(self.evaluations_path, EVALUATION_COLUMNS, row)
        for key in ("success_rate", "collision_rate", "return"):
            self.tensorboard.add_scalar(f"eval/{key}", row[key], int(row["episode"]))

    def close(self) -> None:
        self.tensorboard.flush()
        self.tensorboard.close()


def read_csv(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))


def plot_learning_curve(out: str | Path, path: str | Path | None = None, window: int = 10) -> Path:
    """PNG of training success (per episode and its moving mean), greedy evaluations and returns."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    path = Path(path) if path is not None else out / CURVE_FILE
    rows = read_csv(out / METRICS_FILE)
    evaluations = read_csv(out / EVALUATIONS_FILE)
    episodes = np.array([int(r["episode"]) for r in rows])
    success = np.array([float(r["success_rate"]) for r in rows])
    returns = np.array([float(r["return"]) for r in rows])
    collisions = np.array([float(r["collision_rate"]) for r in rows])

    def moving(values):
        return np.array([values[max(0, i - window + 1): i + 1].mean() for i in range(len(values))])

    figure, (top, bottom) = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    if len(rows):
        top.plot(episodes, 100 * success, ".", alpha=0.3, color="tab:blue", label="training episode")
        top.plot(episodes, 100 * moving(success), color="tab:blue", label=f"training, mean of {window}")
        top.plot(episodes, 100 * moving(collisions), color="tab:red", alpha=0.7, label=f"collisions, mean of {window}")
        bottom.plot(episodes, returns, ".", alpha=0.3, color="tab:green")
        bottom.plot(episodes, moving(returns), color="tab:green", label=f"return per UAV, mean of {window}")
    if evaluations:
        top.plot([int(r["episode"]) for r in evaluations], [100 * float(r["success_rate"]) for r in evaluations],
                 "o-", color="black", label="greedy evaluation (held-out seeds)")
    top.set_ylabel("success rate (%)")
    top.set_ylim(-2, 102)
    top.grid(alpha=0.3)
    top.legend(loc="upper left", fontsize=8)
    bottom.set_xlabel("episode")
    bottom.set_ylabel("return")
    bottom.grid(alpha=0.3)
    bottom.legend(loc="upper left", fontsize=8)
    figure.suptitle(f"crl finetune: {out.name}")
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)
    return path


# ---------------------------------------------------------------- checkpoints


def _checkpoint_path(out: Path) -> Path:
    return out / CHECKPOINTS / LAST


def read_checkpoint(path: Path) -> dict:
    return read_torch_file(path, CHECKPOINT_FORMAT, CHECKPOINT_FORMAT_VERSION, "crl finetune checkpoint",
                           "start a new run in another --out")


def _check_resumable(cfg: FinetuneConfig, state: dict) -> None:
    stored, current = state["config"], to_dict(cfg)
    differing = [key for key in current if key not in RESUME_MAY_CHANGE and stored.get(key) != current[key]]
    if differing:
        raise UserError(
            f"--resume: the run in {cfg.out!r} was made with other settings ({', '.join(differing)}); "
            "resume it with the same ones, or start a new run in another --out"
        )


# ---------------------------------------------------------------- the stage


class Finetuner:
    """The online loop's state: agent, replay, env, counters and RNGs; ``finetune`` drives it."""

    def __init__(self, cfg: FinetuneConfig):
        self.out = Path(cfg.out)
        self.device = resolve_device(cfg.device)
        spec, encoder, decoder, self.encoder_metadata = load_pretrained(cfg)
        self.cfg = cfg = resolve(cfg, self.encoder_metadata)
        torch.manual_seed(cfg.seed)
        self.agent = SACAgent(cfg, spec, encoder, decoder, self.device)
        self.other_variants = []
        if self.agent.views_needed:
            self.other_variants = list(dict.fromkeys(v for v in cfg.intervention_variants if v != cfg.sim.shape))
        buffer_seed = int(np.random.SeedSequence([cfg.seed, 2]).generate_state(1)[0])
        if self.agent.uses_images:
            self.buffer = ImageReplayBuffer(cfg.replay_capacity, spec.stack, spec.image_size,
                                            len(self.other_variants), seed=buffer_seed)
        else:
            self.buffer = LatentReplayBuffer(cfg.replay_capacity, spec.feature_dim, seed=buffer_seed)
        self.random_actions = np.random.default_rng([cfg.seed, 3])
        self.env = MultiUAVEnv(cfg.sim)
        self.rollout = Rollout(self.env, self.agent, self.buffer, self.other_variants, self.device)
        self.episode = 0  # completed training episodes
        self.updates = 0
        self.uav_steps = 0
        self.seconds = 0.0
        self.evaluations: list[dict] = []
        self.checkpoint_episode: int | None = None
        self.resume_note: str | None = None
        self.recent_success: list[float] = []

    # ------------------------------------------------------------ state
    def save_checkpoint(self) -> Path:
        folder = self.out / CHECKPOINTS
        folder.mkdir(parents=True, exist_ok=True)
        replay_file = None
        if self.cfg.save_replay:
            replay_file = f"replay-{self.episode:05d}.npz"
            self.buffer.save(folder / replay_file)
        state = {
            "format": CHECKPOINT_FORMAT, "version": CHECKPOINT_FORMAT_VERSION, "crl_version": crl.__version__,
            "config": to_dict(self.cfg), "spec": self.agent.spec.to_dict(),
            "agent": self.agent.training_state(),
            "episode": self.episode, "updates": self.updates, "uav_steps": self.uav_steps, "seconds": self.seconds,
            "recent_success": list(self.recent_success), "evaluations": list(self.evaluations),
            "rng": {"torch": torch.get_rng_state(), "random_actions": self.random_actions.bit_generator.state,
                    "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else []},
            "buffer": self.buffer.state(), "replay_file": replay_file,
        }
        path = _checkpoint_path(self.out)
        atomic_torch_save(state, path)
        for old in folder.glob("replay-*.npz"):  # only the replay that last.pt names is kept
            if old.name != replay_file:
                old.unlink()
                sidecar(old).unlink(missing_ok=True)
        self.save_policy()
        self.checkpoint_episode = self.episode
        return path

    def save_policy(self) -> Path:
        return save_policy(self.out / POLICY_FILE, self.agent, self.cfg, {
            "episode": self.episode, "updates": self.updates, "encoder": self.cfg.encoder,
            "encoder_objective": self.encoder_metadata.get("objective"), "crl_version": crl.__version__,
        })

    def load_checkpoint(self) -> None:
        path = _checkpoint_path(self.out)
        if not path.is_file():
            raise UserError(f"--resume: {str(self.out)!r} holds no checkpoint ({str(path)!r} is missing); "
                            "run without --resume to start")
        state = read_checkpoint(path)
        _check_resumable(self.cfg, state)
        self.agent.load_training_state(state["agent"])
        self.episode, self.updates = int(state["episode"]), int(state["updates"])
        self.uav_steps, self.seconds = int(state["uav_steps"]), float(state["seconds"])
        self.recent_success = list(state["recent_success"])
        self.evaluations = list(state["evaluations"])
        torch.set_rng_state(state["rng"]["torch"])
        if state["rng"]["cuda"] and torch.cuda.is_available():
            torch.cuda.set_rng_state_all(state["rng"]["cuda"])
        self.random_actions.bit_generator.state = state["rng"]["random_actions"]
        self.buffer.load_state(state["buffer"])
        if state["replay_file"]:
            self.buffer.load(path.parent / state["replay_file"])
            self.resume_note = f"resumed from episode {self.episode} with its replay buffer (continues exactly)"
        else:  # no replay kept: refill from scratch, sampling still seeded
            self.buffer.position = self.buffer.size = 0
            self.resume_note = (f"resumed from episode {self.episode} without its replay buffer (save_replay was off): "
                                "the buffer refills from new episodes, so the run differs from an uninterrupted one")
        self.checkpoint_episode = self.episode

    # ------------------------------------------------------------ steps
    def train_episode(self) -> dict:
        cfg = self.cfg
        warmup = self.episode < cfg.warmup_episodes
        started = time.perf_counter()
        stats = self.rollout.run(episode_seed(cfg.seed, self.episode), self.random_actions if warmup else None)
        rollout_seconds = time.perf_counter() - started
        losses: dict[str, list[float]] = {}
        update_started = time.perf_counter()
        updates = 0
        if len(self.buffer) >= cfg.batch_size:
            for _ in range(cfg.updates_per_episode):
                batch = self.buffer.sample(cfg.batch_size, self.device)
                try:
                    values = self.agent.update(batch, self.updates)
                except LossNotFinite as error:
                    raise self._diverged(error) from None
                for key, value in values.items():
                    losses.setdefault(key, []).append(value)
                self.updates += 1
                updates += 1
        update_seconds = time.perf_counter() - update_started
        self.episode += 1
        self.uav_steps += stats.uav_steps
        self.seconds += rollout_seconds + update_seconds
        self.recent_success = (self.recent_success + [stats.success_rate])[-10:]
        row = {
            "episode": self.episode, "uav_steps": self.uav_steps, "updates": self.updates,
            "seconds": round(self.seconds, 2), "return": float(stats.returns.mean()),
            "success_rate": stats.success_rate, "collision_rate": stats.collision_rate,
            "timeout_rate": stats.timeout_rate, "episode_steps": stats.steps, "random_actions": int(warmup),
            "uav_steps_per_s": stats.uav_steps / max(rollout_seconds, 1e-9),
            "updates_per_s": updates / update_seconds if updates else 0.0,
        }
        row.update({key: float(np.mean(values)) for key, values in losses.items()})
        return row

    def _diverged(self, error: LossNotFinite) -> LossNotFinite:
        where = f"at update {self.updates} (episode {self.episode + 1})"
        if self.checkpoint_episode is None:
            kept = "no checkpoint had been written yet"
        else:
            kept = (f"the last good checkpoint {str(_checkpoint_path(self.out))!r} (episode {self.checkpoint_episode}) "
                    "is kept; continue from it with --resume")
        return LossNotFinite(f"training stopped: the {error} {where}; {kept}; a lower --lr may help")

    def evaluate(self) -> dict:
        """The greedy policy on ``eval_episodes`` held-out scenes; nothing is stored or learnt."""
        cfg = self.cfg
        outcomes, returns = [], []
        for k in range(cfg.eval_episodes):
            stats = self.rollout.run(episode_seed(cfg.seed, k, stream=1), learn=False)
            outcomes += stats.outcomes
            returns.append(stats.returns.mean())
        row = {
            "episode": self.episode, "episodes": cfg.eval_episodes,
            "success_rate": float(np.mean([o == "arrived" for o in outcomes])),
            "collision_rate": float(np.mean([o in CRASHES for o in outcomes])),
            "timeout_rate": float(np.mean([o == "timeout" for o in outcomes])),
            "return": float(np.mean(returns)),
        }
        self.evaluations.append(row)
        return row

    def evaluation_due(self) -> bool:
        cfg = self.cfg
        if cfg.eval_episodes == 0:
            return False
        if self.episode == cfg.episodes:
            return True
        return cfg.eval_every > 0 and self.episode % cfg.eval_every == 0

    def close(self) -> None:
        self.env.close()


def _progress(enabled: bool):
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    return Progress(
        TextColumn("finetune"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[status]}"),
        TimeElapsedColumn(), TimeRemainingColumn(), disable=not enabled,
    )


def finetune(cfg: FinetuneConfig, show_progress: bool = True) -> FinetuneResult:
    """Train in ``cfg.out`` (from its first write on, holding its writer lock) on ``torch_threads`` threads;
    the caller's thread count comes back."""
    validate(cfg)
    threads = torch_threads(cfg.torch_threads) if cfg.torch_threads else contextlib.nullcontext()
    kept = "the last checkpoint is kept: free some space and continue with --resume"
    with contextlib.ExitStack() as held, threads, disk_full_is_user_error(cfg.out, kept):
        return _finetune(cfg, show_progress, lambda: held.enter_context(folder_lock(cfg.out, "finetune run folder")))


def _finetune(cfg: FinetuneConfig, show_progress: bool, lock_out) -> FinetuneResult:
    out = Path(cfg.out)
    if not cfg.resume and _checkpoint_path(out).exists():
        raise UserError(f"{str(out)!r} already holds a finetune run; continue it with --resume, or choose another --out")
    runner = Finetuner(cfg)
    cfg = runner.cfg  # with the defaults that depend on the encoder filled in
    resumed_from = None
    try:
        if cfg.resume:
            runner.load_checkpoint()
            resumed_from = runner.episode
        lock_out()  # everything above only read; a second writer is refused here, before the first write
        out.mkdir(parents=True, exist_ok=True)
        dump_yaml(cfg, out / "config.yaml")
        log = RunLog(out, resumed_from)
        try:
            with _progress(show_progress) as progress:
                task = progress.add_task("finetune", total=cfg.episodes, completed=runner.episode, status="")
                if runner.episode == 0 and cfg.eval_every > 0 and cfg.eval_episodes > 0:
                    log.evaluation(runner.evaluate())  # the untrained policy, for the curve's start
                while runner.episode < cfg.episodes:
                    row = runner.train_episode()
                    log.episode(row)
                    if runner.evaluation_due():
                        log.evaluation(runner.evaluate())
                    if runner.episode % cfg.checkpoint_every == 0 or runner.episode == cfg.episodes:
                        runner.save_checkpoint()
                    progress.update(task, completed=runner.episode, status=(
                        f"return {row['return']:7.2f}  success {100 * row['success_rate']:5.1f}% "
                        f"(last 10: {100 * np.mean(runner.recent_success):5.1f}%)  {row['updates_per_s']:6.1f} upd/s"))
            if runner.checkpoint_episode != runner.episode:  # e.g. resumed at the end already
                runner.save_checkpoint()
        finally:
            log.close()
        plot_learning_curve(out)
    finally:
        runner.close()
    return FinetuneResult(
        out=out, policy_path=out / POLICY_FILE, checkpoint_path=_checkpoint_path(out), episodes=runner.episode,
        updates=runner.updates, uav_steps=runner.uav_steps, seconds=runner.seconds,
        train_success_rate=float(np.mean(runner.recent_success)) if runner.recent_success else 0.0,
        evaluations=list(runner.evaluations), resumed_from_episode=resumed_from, resume_note=runner.resume_note,
    )
