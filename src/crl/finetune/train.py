"""``finetune(cfg)``: online SAC for every UAV on one shared policy, episode by episode.

Centralised training, decentralised execution: each UAV acts with the shared policy on its
own observation, every flying UAV's transition goes into one replay buffer, and after each
episode the agent makes ``updates_per_episode`` updates on batches from it.

The run folder holds ``config.yaml``, ``metrics.csv`` and ``evaluations.csv`` and ``tensorboard/``
(``run_log``), ``checkpoints/last.pt`` (``checkpoints``), ``policy.pt`` (what ``crl evaluate`` and
``crl collect --policy`` fly), ``policies/episode-NNNNN.pt`` (the policy of every validation, for
checkpoint selection: ``selection``) and ``learning_curve.png``. The rollout itself is ``rollout``.

Training episode k flies the scene of ``crl.seeds.training_episode(seed, k)`` alone; validation
flies seen scenes (the training shape, clear and rain in turn) from its own ``validation`` stream,
so no validation or test scene is ever trained on. Together with the saved RNG states and
replay this makes a resumed run continue exactly as an uninterrupted one would.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

import crl
from crl import seeds
from crl.config import RANDOM_ENCODER, FinetuneConfig, LossConfig, dump_yaml, from_dict, to_dict, validate
from crl.config.worlds import world_id, world_name
from crl.errors import UserError, disk_full_is_user_error, resume_advice
from crl.external_encoders import build, canonical, is_factory
from crl.files import atomic_write_text
from crl.finetune.agent import LossNotFinite, SACAgent
from crl.finetune.algorithms import check_algorithm, get_algorithm
from crl.finetune.checkpoints import RunState, checkpoint_path, read_checkpoint_to_resume, write_checkpoint
from crl.finetune.methods import check_finetune, check_views, get_method
from crl.finetune.policy_file import save_policy
from crl.finetune.replay import ImageReplayBuffer, LatentReplayBuffer
from crl.finetune.rollout import Rollout
from crl.finetune.run_log import RunLog
from crl.finetune.selection import validation_policy_path
from crl.jsonio import strict_dumps
from crl.learning_curves import plot_learning_curves
from crl.locks import held_from_first_write
from crl.nets import EncoderMetadata, EncoderSpec, check_spec, read_encoder_file, torch_threads
from crl.pretrain.loss_forms import resolve_loss
from crl.progress import StageProgress
from crl.run_files import CONFIG_YAML, DIVERGED_JSON, LEARNING_CURVE_PNG, POLICY_PT, locked_run_folder
from crl.sim import MultiUAVEnv

logger = logging.getLogger(__name__)
FINETUNE_STREAMS = ("train", "warmup", "replay", "init", "augment", "validation")
"""The ``crl.seeds`` streams a finetune run draws from; its policy files record them."""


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
    diverged: str | None = None
    """Where and why training stopped at a non-finite loss (``keep_on_divergence``), else None."""

    def summary(self) -> str:
        text = (f"{self.out}: {self.episodes} episodes, {self.updates} updates, {self.uav_steps} UAV-steps in "
                f"{self.seconds:.0f} s; training success (last 10 episodes) {100 * self.train_success_rate:.1f}%")
        if self.evaluations:
            last = self.evaluations[-1]
            text += (f"; greedy evaluation after episode {last['episode']}: success {100 * last['success_rate']:.1f}%, "
                     f"collisions {100 * last['collision_rate']:.1f}%")
        if self.diverged:
            text += f"; {self.diverged}"
        return text + f"; policy {self.policy_path}"


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise UserError(f"device {name!r} was asked for but this machine has no CUDA device; use --device cpu")
    return torch.device(name)


def load_pretrained(cfg: FinetuneConfig):
    """(spec, encoder, decoder, metadata) for the run: the pretrained file's, checked against the sim,
    or a fresh spec."""
    expected = EncoderSpec.from_sim(cfg.sim, feature_dim=cfg.feature_dim)
    if not cfg.encoder:
        return expected, None, None, EncoderMetadata()
    if cfg.encoder == RANDOM_ENCODER:  # the agent's seeded initial weights, kept as they are under frozen
        return expected, None, None, EncoderMetadata(objective=RANDOM_ENCODER)
    if is_factory(cfg.encoder):  # a researcher's own module, checked by one pass on the world's depth
        built = build(cfg.encoder, cfg.sim.stack, cfg.sim.image_size)
        return (dataclasses.replace(expected, feature_dim=built.feature_dim), built.module, None,
                EncoderMetadata(factory=canonical(cfg.encoder)))
    loaded = read_encoder_file(cfg.encoder)
    check_spec(loaded.spec, expected, where=f"encoder {cfg.encoder!r}")
    warn_other_world(loaded.metadata, cfg)
    return loaded.spec, loaded.encoder, loaded.decoder, loaded.metadata


def warn_other_world(encoder_metadata: EncoderMetadata, cfg: FinetuneConfig) -> None:
    """Training on an encoder pretrained in another world is allowed (a transfer experiment), never silent."""
    trained = encoder_metadata.world_id
    if trained and trained != world_id(cfg.sim):
        logger.warning("encoder %s was pretrained in world %s (%s); this finetune flies world %s (%s)", cfg.encoder,
                       encoder_metadata.world, trained, world_name(cfg.sim), world_id(cfg.sim))


def resolve(cfg: FinetuneConfig, encoder_metadata: EncoderMetadata) -> FinetuneConfig:
    """The config with every default that depends on something else filled in, as checkpoints record it."""
    objective = cfg.online_objective
    if cfg.mode_name == "online-crl" and objective is None:
        objective = encoder_metadata.objective or "crl"
    if cfg.mode_name == "online-crl":
        check_views(cfg, objective)
    return dataclasses.replace(cfg, encoder_mode=cfg.mode_name, method=cfg.method_name, online_objective=objective,
                               loss=resolve_loss(cfg.loss or pretraining_loss(encoder_metadata)),
                               method_settings=get_method(cfg.method_name).stored_settings(cfg),
                               algorithm_settings=get_algorithm(cfg.algorithm).stored_settings(cfg))


def pretraining_loss(encoder_metadata: EncoderMetadata) -> LossConfig:
    """The loss form and weights the encoder was pretrained with: one home for the CRL weights
    (the defaults without an encoder, or for a file from before the loss had its own section)."""
    stored = encoder_metadata.pretraining_loss()
    return from_dict(LossConfig, stored) if isinstance(stored, dict) else LossConfig()


class Finetuner:
    """The online loop's state: agent, replay, env, counters and RNGs; ``finetune`` drives it."""

    def __init__(self, cfg: FinetuneConfig):
        self.out = Path(cfg.out)
        self.device = resolve_device(cfg.device)
        spec, encoder, decoder, self.encoder_metadata = load_pretrained(cfg)
        self.cfg = cfg = resolve(cfg, self.encoder_metadata)
        if cfg.input_pooling != 1:  # the positive control: the same encoder on a coarser view
            spec = dataclasses.replace(spec, input_pooling=cfg.input_pooling)
        self.algorithm = get_algorithm(cfg.algorithm)
        self.algorithm_settings = self.algorithm.settings_of(cfg)
        self.teacher = None
        """The algorithm's teacher policy, if it has one (built on first use)."""
        torch.manual_seed(seeds.seed_of("init", cfg.seed))
        self.agent = SACAgent(cfg, spec, encoder, decoder, self.device)
        self.other_variants = []
        if self.agent.views_needed:
            self.other_variants = list(dict.fromkeys(v for v in cfg.intervention_variants if v != cfg.sim.shape))
        buffer_seed = seeds.stream("replay", cfg.seed)[0]
        if self.agent.uses_images:
            self.buffer = ImageReplayBuffer(cfg.replay_capacity, spec.stack, spec.image_size,
                                            len(self.other_variants), seed=buffer_seed)
        else:
            self.buffer = LatentReplayBuffer(cfg.replay_capacity, spec.feature_dim, seed=buffer_seed)
        self.random_actions = np.random.default_rng(seeds.stream("warmup", cfg.seed)[0])
        self.env = MultiUAVEnv(cfg.sim)
        self.rollout = Rollout(self.env, self.agent, self.buffer, self.other_variants, self.device)
        self.validation_rollouts: dict[tuple[str, str], Rollout] = {}  # per (shape, weather), built when first met
        self.state = RunState()
        """Counters, recent success and validations: what a checkpoint keeps beside the agent, RNGs and replay."""
        self.checkpoint_episode: int | None = None
        self.resume_note: str | None = None

    # ------------------------------------------------------------ state
    def state_dict(self) -> dict:
        """Everything a resumed run needs to continue exactly, bar the replay buffer's contents (its counters are
        here; ``save_checkpoint`` writes the contents beside it)."""
        return {"config": to_dict(self.cfg), "spec": self.agent.spec.to_dict(), "agent": self.agent.training_state(),
                **self.state.to_dict(),
                "rng": {"torch": torch.get_rng_state(), "random_actions": self.random_actions.bit_generator.state,
                        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else []},
                "buffer": self.buffer.state()}

    def load_state_dict(self, state: dict) -> None:
        """``state_dict``'s inverse (the replay buffer's contents are ``load_checkpoint``'s)."""
        self.agent.load_training_state(state["agent"])
        self.state = RunState.from_dict(state)
        torch.set_rng_state(state["rng"]["torch"])
        if state["rng"]["cuda"] and torch.cuda.is_available():
            torch.cuda.set_rng_state_all(state["rng"]["cuda"])
        self.random_actions.bit_generator.state = state["rng"]["random_actions"]
        self.buffer.load_state(state["buffer"])

    def save_checkpoint(self) -> Path:
        keeps_replay = self.cfg.save_replay or self.algorithm.keeps_replay
        path = write_checkpoint(self.out, self.state_dict(), self.buffer if keeps_replay else None)
        self.save_policy()
        self.checkpoint_episode = self.state.episode
        return path

    def save_policy(self, path: Path | None = None) -> Path:
        return save_policy(path or self.out / POLICY_PT, self.agent, self.cfg, {
            "episode": self.state.episode, "updates": self.state.updates, "encoder": self.cfg.encoder,
            "encoder_objective": self.encoder_metadata.objective,
            "encoder_pretrain_seed": self.encoder_metadata.config.get("seed"), "crl_version": crl.__version__,
            "seed_streams": seeds.record(FINETUNE_STREAMS, self.cfg.seed),
        }, encoder_factory=self.encoder_metadata.factory)

    def load_checkpoint(self) -> None:
        """Continue from ``last.pt``; ``resume_note`` says whether exactly (with its replay buffer)."""
        state, replay = read_checkpoint_to_resume(self.cfg)
        self.load_state_dict(state)
        self.checkpoint_episode = self.state.episode
        if replay is not None:
            self.buffer.load(replay)
            self.resume_note = f"resumed from episode {self.state.episode} with its replay buffer (continues exactly)"
            return
        self.buffer.position = self.buffer.size = 0  # no replay kept: refill from scratch, sampling still seeded
        self.resume_note = (f"resumed from episode {self.state.episode} without its replay buffer (save_replay was "
                            "off): the buffer refills from new episodes, so the run differs from an uninterrupted one")

    # ------------------------------------------------------------ steps
    def train_episode(self) -> dict:
        cfg = self.cfg
        warmup = self.state.episode < cfg.warmup_episodes
        started = time.perf_counter()
        reset_seed = seeds.training_episode(cfg.seed, self.state.episode)
        stats = self.algorithm.fly(self, reset_seed, warmup)
        rollout_seconds = time.perf_counter() - started
        losses: dict[str, list[float]] = {}
        update_started = time.perf_counter()
        updates = 0
        if len(self.buffer) >= cfg.batch_size:
            for _ in range(cfg.updates_per_episode):
                batch = self.buffer.sample(cfg.batch_size, self.device)
                try:
                    values = self.algorithm.update(self, batch, self.state.updates)
                except LossNotFinite as error:
                    raise self._diverged(error) from None
                for key, value in values.items():
                    losses.setdefault(key, []).append(value)
                self.state.updates += 1
                updates += 1
        update_seconds = time.perf_counter() - update_started
        self.state.episode += 1
        self.state.uav_steps += stats.uav_steps
        self.state.seconds += rollout_seconds + update_seconds
        self.state.recent_success = (self.state.recent_success + [stats.success_rate])[-10:]
        row = {
            "episode": self.state.episode, "reset_seed": reset_seed, "uav_steps": self.state.uav_steps,
            "updates": self.state.updates,
            "seconds": round(self.state.seconds, 2), "return": float(stats.returns.mean()),
            "success_rate": stats.success_rate, "collision_rate": stats.collision_rate,
            "timeout_rate": stats.timeout_rate, "episode_steps": stats.steps, "random_actions": int(warmup),
            "uav_steps_per_s": stats.uav_steps / max(rollout_seconds, 1e-9),
            "updates_per_s": updates / update_seconds if updates else 0.0,
        }
        row.update({key: float(np.mean(values)) for key, values in losses.items()})
        return row

    def _diverged(self, error: LossNotFinite) -> LossNotFinite:
        where = f"at update {self.state.updates} (episode {self.state.episode + 1})"
        if self.checkpoint_episode is None:
            kept = "no checkpoint had been written yet"
        else:
            kept = (f"the last good checkpoint {str(checkpoint_path(self.out))!r} (episode {self.checkpoint_episode}) "
                    "is kept; continue from it with --resume")
        return LossNotFinite(
            f"training stopped: the {error} {where}; {kept}; a lower learning rate (--set lr=...) may help")

    def _validation_rollout(self, shape: str, weather: str) -> Rollout:
        if (shape, weather) not in self.validation_rollouts:
            sim = self.cfg.sim
            env = self.env if (shape, weather) == (sim.shape, sim.weather) else MultiUAVEnv(
                dataclasses.replace(sim, shape=shape, weather=weather))
            self.validation_rollouts[shape, weather] = Rollout(env, self.agent, self.buffer, [], self.device)
        return self.validation_rollouts[shape, weather]

    def evaluate(self) -> list[dict]:
        """Validation: the greedy policy on ``eval_episodes`` seen scenes (the ``validation_shapes`` in turn, each
        round in the next of ``validation_weathers``) from the validation stream; nothing is stored or learnt. The
        policy is kept, so that a checkpoint can be selected by these rows (``crl.finetune.selection``)."""
        cfg = self.cfg
        shapes, weathers = cfg.validation_shapes, cfg.validation_weathers
        rows = []
        for k in range(cfg.eval_episodes):
            shape, weather = shapes[k % len(shapes)], weathers[(k // len(shapes)) % len(weathers)]
            reset_seed = seeds.validation_episode(cfg.seed, k)
            stats = self._validation_rollout(shape, weather).run(reset_seed, learn=False)
            rows.append({"uav_steps": self.state.uav_steps, "episode": self.state.episode, "validation_episode": k,
                         "reset_seed": reset_seed,
                         "shape": shape, "weather": weather, "success_rate": stats.success_rate,
                         "collision_rate": stats.collision_rate, "timeout_rate": stats.timeout_rate,
                         "return": float(stats.returns.mean())})
        summary = {"uav_steps": self.state.uav_steps, "episode": self.state.episode, "episodes": cfg.eval_episodes,
                   **{key: float(np.mean([r[key] for r in rows]))
                      for key in ("success_rate", "collision_rate", "timeout_rate", "return")}}
        self.state.evaluations.append(summary)
        self.save_policy(validation_policy_path(self.out, self.state.episode))
        return rows

    def evaluation_due(self) -> bool:
        cfg = self.cfg
        if cfg.eval_episodes == 0:
            return False
        if self.state.episode == cfg.episodes:
            return True
        return cfg.eval_every > 0 and self.state.episode % cfg.eval_every == 0

    def close(self) -> None:
        for rollout in self.validation_rollouts.values():
            if rollout.env is not self.env:
                rollout.env.close()
        self.env.close()


def finetune(cfg: FinetuneConfig, show_progress: bool = True) -> FinetuneResult:
    """Train in ``cfg.out`` (from its first write on, holding its writer lock) on ``torch_threads`` threads;
    the caller's thread count comes back."""
    validate(cfg)
    check_finetune(cfg)
    check_algorithm(cfg)
    threads = torch_threads(cfg.torch_threads) if cfg.torch_threads else contextlib.nullcontext()
    kept = resume_advice(checkpoint_path(Path(cfg.out)),
                         "the last checkpoint is kept: free some space and continue with --resume")
    with held_from_first_write(lambda: locked_run_folder(cfg.out, "finetune run")) as lock_out, threads, \
            disk_full_is_user_error(cfg.out, kept):
        return _finetune(cfg, show_progress, lock_out)


def _finetune(cfg: FinetuneConfig, show_progress: bool, lock_out) -> FinetuneResult:
    out = Path(cfg.out)
    if cfg.wandb_project:
        from crl.integrations.wandb import require_wandb

        require_wandb()  # a missing extra fails before any work
    if not cfg.resume and checkpoint_path(out).exists():
        raise UserError(f"{str(out)!r} already holds a finetune run; "
                        "continue it with --resume, or choose another --out")
    runner = Finetuner(cfg)
    cfg = runner.cfg  # with the defaults that depend on the encoder filled in
    resumed_from = None
    try:
        if cfg.resume:
            runner.load_checkpoint()
            resumed_from = runner.state.episode
        lock_out()  # everything above only read; a second writer is refused here, before the first write
        out.mkdir(parents=True, exist_ok=True)
        dump_yaml(cfg, out / CONFIG_YAML)
        wandb_run = None
        if cfg.wandb_project:
            from crl.integrations.wandb import start_run

            wandb_run = start_run(cfg.wandb_project, out, to_dict(cfg), resume=cfg.resume, group=cfg.wandb_group)
        log = RunLog(out, resumed_from, resume_step=runner.state.uav_steps, wandb_run=wandb_run, settings=to_dict(cfg),
                     num_uavs=cfg.sim.num_uavs)
        diverged = None
        try:
            with StageProgress("finetune", cfg.episodes, runner.state.episode, show_progress) as progress:
                if runner.state.episode == 0 and cfg.eval_every > 0 and cfg.eval_episodes > 0:
                    log.evaluation(runner.evaluate())  # the untrained policy, for the curve's start
                while runner.state.episode < cfg.episodes:
                    try:
                        row = runner.train_episode()
                    except LossNotFinite as error:
                        if not (cfg.keep_on_divergence and runner.state.evaluations):
                            raise
                        diverged = record_divergence(out, str(error), runner.state.episode, runner.state.updates)
                        break
                    log.episode(row)
                    if runner.evaluation_due():
                        log.evaluation(runner.evaluate())
                    if runner.state.episode % cfg.checkpoint_every == 0 or runner.state.episode == cfg.episodes:
                        runner.save_checkpoint()
                    progress.update(runner.state.episode, (
                        f"return {row['return']:7.2f}  success {100 * row['success_rate']:5.1f}% "
                        f"(last 10: {100 * np.mean(runner.state.recent_success):5.1f}%)  "
                        f"{row['updates_per_s']:6.1f} upd/s"))
            if diverged is None and runner.checkpoint_episode != runner.state.episode:  # e.g. resumed at the end
                runner.save_checkpoint()
        finally:
            log.close()
        plot_learning_curves([out], out / LEARNING_CURVE_PNG, labels=[f"crl finetune: {out.name}"])
    finally:
        runner.close()
    return FinetuneResult(
        out=out, policy_path=out / POLICY_PT, checkpoint_path=checkpoint_path(out), episodes=runner.state.episode,
        updates=runner.state.updates, uav_steps=runner.state.uav_steps, seconds=runner.state.seconds,
        train_success_rate=float(np.mean(runner.state.recent_success)) if runner.state.recent_success else 0.0,
        evaluations=list(runner.state.evaluations), resumed_from_episode=resumed_from, resume_note=runner.resume_note,
        diverged=diverged,
    )


def record_divergence(out: Path, error: str, episode: int, updates: int) -> str:
    """Write ``diverged.json`` and warn: the run ends here with its validated policies kept."""
    text = f"diverged in episode {episode + 1} (update {updates}): {error}"
    atomic_write_text(out / DIVERGED_JSON, strict_dumps({"episode": episode + 1, "updates": updates, "error": error}))
    logger.warning("%s: %s; the policies validated before it are kept", out, text)
    return text
