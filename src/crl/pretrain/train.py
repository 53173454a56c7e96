"""``pretrain(cfg)``: train the encoder with Lightning, export ``encoder.pt``, probe it.

The run folder holds ``config.yaml``, ``data_fingerprint.txt`` (the dataset's), ``checkpoints/`` (``last.ckpt`` and the
newest epoch's), ``logs/version_N/metrics.csv`` and ``tensorboard/version_N/`` (one version per launch, one event file,
each point once; its hparams tab holds the settings beside the final metrics and probes), ``wandb/`` with
``wandb_project`` set, the exported ``encoder.pt`` and the probes (``probe.json`` and PNGs) on the validation split.
"""

from __future__ import annotations

import contextlib
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import crl
from crl import seeds
from crl.config import RESUME_MAY_CHANGE, PretrainConfig, differences, dump_yaml, to_dict, validate
from crl.config.worlds import world_record
from crl.data import open_dataset
from crl.errors import DISK_FULL_ERRNOS, UserError, disk_full_is_user_error, resume_advice
from crl.interrupt import interrupt_at_safe_points, raise_if_interrupted
from crl.locks import LOCK_NAME, held_from_first_write, is_secondary_rank
from crl.pretrain.loss_forms import resolve_loss
from crl.pretrain.objectives import get_objective
from crl.progress import StageProgress, adopt_lightning_logging, interactive
from crl.run_files import (
    CHECKPOINTS_DIR,
    CONFIG_YAML,
    DATA_FINGERPRINT_TXT,
    ENCODER_PT,
    LAST_CKPT,
    check_apart,
    locked_run_folder,
    run_config_for_resume,
)

if TYPE_CHECKING:
    from crl.data import PairedDepthDataset
    from crl.pretrain.probes import ProbeResult



@dataclass
class PretrainResult:
    out: Path
    encoder_path: Path
    checkpoint_path: Path | None
    global_step: int
    epochs: int
    resumed_from: str | None
    metrics: dict[str, float]
    probe: ProbeResult | None
    is_global_zero: bool = True
    """False in the other processes of a multi-process run, which write nothing."""


def resolve_resume(resume: str | None, out: Path) -> str | None:
    """``last`` means this run folder's newest intact checkpoint; anything else is a checkpoint path.

    Lightning writes a checkpoint in place, so a kill while it writes leaves a truncated file; with
    ``last`` the newest epoch checkpoint that is whole is taken instead of a damaged ``last.ckpt``.
    """
    if resume is None:
        return None
    path = out / CHECKPOINTS_DIR / LAST_CKPT if resume == "last" else Path(resume)
    if not path.is_file():
        raise UserError(
            f"checkpoint {str(path)!r} to resume from does not exist; pass a .ckpt path or 'last' "
            f"(which looks in {str(out / CHECKPOINTS_DIR)!r})"
        )
    candidates = [path]
    if resume == "last":  # epoch files are named by zero-padded epoch and step: name order is age order
        candidates += sorted((out / CHECKPOINTS_DIR).glob("epoch*.ckpt"), reverse=True)
    for candidate in candidates:
        if checkpoint_is_whole(candidate):
            return str(candidate)
    raise UserError(f"checkpoint {str(path)!r} is damaged or truncated (its zip CRC check fails) and no intact "
                    "epoch checkpoint is beside it; start a new run in another --out")


def checkpoint_is_whole(path: Path) -> bool:
    """A torch checkpoint is a zip archive with a CRC-32 per record: reading it through checks them all (a
    damaged directory can also fail to decode a member's name: ValueError)."""
    try:
        with zipfile.ZipFile(path) as archive:
            return archive.testzip() is None
    except (zipfile.BadZipFile, OSError, EOFError, ValueError):
        return False


def loader_workers(requested: int, gpu: bool) -> int:
    """-1 (auto): no worker processes on the CPU, where they only take cores from training; 2 on a GPU."""
    if requested >= 0:
        return requested
    return 2 if gpu else 0


def _check_variants(cfg: PretrainConfig, dataset: PairedDepthDataset) -> None:
    if len(dataset.variants) < get_objective(cfg.objective).min_views:
        raise UserError(
            f"objective {cfg.objective!r} needs two or more obstacle variants; {str(cfg.data)!r} gives "
            f"{dataset.variants} (choose --objective rae or decor, or collect with two variants)"
        )


def check_resumable(cfg: PretrainConfig, checkpoint: str) -> None:
    """Refuse to resume a run made with other settings, before anything is written.

    The settings are the run folder's ``config.yaml`` (the checkpoint's folder, which is ``out``'s
    for ``--resume last``). A changed objective would relabel the encoder; a changed feature size
    can't load the weights.
    """
    import yaml

    run = Path(checkpoint).parent.parent
    if not (run / CONFIG_YAML).is_file() and not (run / LOCK_NAME).exists() \
            and run.resolve() != Path(cfg.out).resolve():
        return  # a checkpoint from outside any crl run: Lightning checks that its weights fit
    stored_path = run_config_for_resume(run)
    try:
        stored = yaml.safe_load(stored_path.read_text()) or {}
    except (yaml.YAMLError, UnicodeDecodeError):
        raise UserError(f"--resume: {str(stored_path)!r} is not readable YAML; "
                        "start a new run in another --out") from None
    current = to_dict(cfg)
    trained_on = stored_data_fingerprint(stored_path.parent)
    same_data = trained_on == open_dataset(cfg.data).manifest["fingerprint"]
    if trained_on is not None and not same_data and str(stored.get("data")) == str(cfg.data):
        raise UserError(
            f"--resume: the dataset at {str(cfg.data)!r} is not the one the run in {str(stored_path.parent)!r} "
            f"trained on (its fingerprint differs from {DATA_FINGERPRINT_TXT}: collected again with other settings?); "
            "resume on that dataset, or start a new run in another --out")
    changes = differences(stored, current, RESUME_MAY_CHANGE, PretrainConfig)
    if same_data:  # a moved dataset is the same dataset
        changes.pop("data", None)
    differing = [f"{key}: {before!r} -> {after!r}" for key, (before, after) in changes.items()]
    if differing:
        raise UserError(
            f"--resume: the run in {str(stored_path.parent)!r} was trained with other settings "
            f"({'; '.join(differing[:4])}); resume it with the same ones, or start a new run in another --out"
        )


def stored_data_fingerprint(run: Path) -> str | None:
    path = run / DATA_FINGERPRINT_TXT
    return path.read_text().strip() if path.is_file() else None


def _plain_progress_callback(show: bool):
    """Plain log lines of steps done (for logs and pipes), in place of Lightning's redrawn bar."""
    import lightning.pytorch as pl

    class PlainProgress(pl.Callback):
        def on_train_start(self, trainer, module) -> None:
            total = int(trainer.estimated_stepping_batches)  # max_steps or max_epochs, whichever comes first
            self.progress = StageProgress("pretrain", total, trainer.global_step, show, unit="steps", plain=True)
            self.progress.__enter__()

        def on_train_batch_end(self, trainer, module, outputs, batch, batch_idx) -> None:
            loss = trainer.callback_metrics.get("loss")
            status = f"epoch {trainer.current_epoch}" + (f", loss {float(loss):.4g}" if loss is not None else "")
            self.progress.update(trainer.global_step, status)

        def on_train_end(self, trainer, module) -> None:
            self.progress.__exit__(None, None, None)

    return PlainProgress()


def _interrupt_at_batch_end():
    """Ctrl-C (a flag while ``interrupt_at_safe_points`` holds) raised between batches, where Lightning's
    graceful shutdown catches it, instead of inside a destructor, which drops it."""
    import lightning.pytorch as pl

    class InterruptAtBatchEnd(pl.Callback):
        def on_train_batch_end(self, trainer, module, outputs, batch, batch_idx) -> None:
            raise_if_interrupted()

        def on_validation_batch_end(self, trainer, module, outputs, batch, batch_idx, dataloader_idx=0) -> None:
            raise_if_interrupted()

    return InterruptAtBatchEnd()


def pretrain(cfg: PretrainConfig, show_progress: bool = True) -> PretrainResult:
    """Train, export and probe; from the first write on holding ``cfg.out``'s writer lock (not in the other
    ranks of a distributed launch, which write nothing of their own). ``show_progress``: Lightning's bar on
    a terminal, plain lines otherwise."""
    validate(cfg)
    get_objective(cfg.objective)
    open_dataset(cfg.data)  # a missing or foreign dataset fails here, before Lightning is imported or a file written
    check_apart(cfg.out, {"dataset": cfg.data})

    def lock() -> contextlib.AbstractContextManager:
        return contextlib.nullcontext() if is_secondary_rank() else locked_run_folder(cfg.out, "pretrain run")

    kept = resume_advice(Path(cfg.out) / CHECKPOINTS_DIR / LAST_CKPT, "continue with --resume last")
    with held_from_first_write(lock) as lock_out, disk_full_is_user_error(cfg.out, kept):
        return _pretrain(cfg, lock_out, show_progress)


def damaged_data_error(cfg: PretrainConfig, error: Exception) -> UserError:
    return UserError(f"reading the dataset {str(cfg.data)!r} failed ({str(error).strip().splitlines()[0]}); "
                     f"run `crl data check {cfg.data}` to see what is damaged")


def _pretrain(cfg: PretrainConfig, lock_out, show_progress: bool) -> PretrainResult:
    out = Path(cfg.out)
    if cfg.wandb_project:
        from crl.integrations.wandb import require_wandb

        require_wandb()  # a missing extra fails here too
    import lightning.pytorch as pl
    import torch
    from lightning.fabric.utilities.exceptions import MisconfigurationException
    from lightning.pytorch.callbacks import ModelCheckpoint, TQDMProgressBar
    from lightning.pytorch.loggers import CSVLogger

    from crl.nets import EncoderMetadata, EncoderSpec, save_encoder
    from crl.pretrain.datamodule import PairedDataModule
    from crl.pretrain.module import PretrainModule
    from crl.pretrain.probes import probe_encoder

    loss = resolve_loss(cfg.loss)  # the weights in use: encoder.pt keeps them, whatever a form's defaults become
    adopt_lightning_logging()
    pretrain_seed = seeds.seed_of("pretrain", cfg.seed)
    pl.seed_everything(pretrain_seed, workers=True, verbose=False)
    accelerator_is_gpu = cfg.accelerator in ("gpu", "cuda") or (cfg.accelerator == "auto" and torch.cuda.is_available())
    ckpt_path = resolve_resume(cfg.resume, out)
    if ckpt_path is None and (out / CHECKPOINTS_DIR / LAST_CKPT).exists():
        raise UserError(
            f"{str(out)!r} already holds a pretrain run; continue it with --resume last, "
            "or choose another --out"
        )
    if ckpt_path is not None:
        check_resumable(cfg, ckpt_path)
    try:
        data = PairedDataModule(
            cfg.data, cfg.stack, cfg.variants, cfg.batch_size, loader_workers(cfg.num_workers, accelerator_is_gpu),
            cfg.val_fraction, cfg.seed,  # which collected episodes are held out: a split of the data, not a stream
            pin_memory=accelerator_is_gpu, shuffle_block_rows=cfg.shuffle_block_rows,
        )
    except (OSError, KeyError) as error:  # h5py's errors for damaged files
        raise damaged_data_error(cfg, error) from None
    _check_variants(cfg, data.train_set)
    spec = EncoderSpec.for_dataset(data.train_set, feature_dim=cfg.feature_dim)
    module = PretrainModule.from_config(cfg, spec)

    # The newest epoch's checkpoint plus last.ckpt (also written when max_steps stops mid-epoch).
    checkpoints = ModelCheckpoint(
        dirpath=out / CHECKPOINTS_DIR, filename="epoch{epoch:03d}-step{step:06d}", auto_insert_metric_name=False,
        save_last=True, enable_version_counter=False,  # a run resumed where it was copied to: last.ckpt, never
    )                                                   # last-v1.ckpt beside a stale last.ckpt that resume would read
    devices = cfg.lightning_devices()
    if isinstance(devices, list) and not (accelerator_is_gpu and torch.cuda.is_available()):
        raise UserError(f"devices {cfg.devices!r} names GPU indices but this run trains on the CPU (no CUDA device "
                        "or --accelerator cpu); give a count such as 1, or auto")
    steps_per_epoch = len(data.train_set) // cfg.batch_size
    loggers = [CSVLogger(out, name="logs"), run_tensorboard_logger(out)]
    if cfg.wandb_project:
        from crl.integrations.wandb import lightning_logger

        loggers.append(lightning_logger(cfg.wandb_project, out, to_dict(cfg), group=cfg.wandb_group))
    bar = show_progress and interactive()
    try:
        trainer = pl.Trainer(
            default_root_dir=out,
            accelerator=cfg.accelerator, devices=devices, num_nodes=cfg.num_nodes,
            strategy=cfg.strategy, precision=cfg.precision,
            max_epochs=cfg.max_epochs if cfg.max_epochs > 0 else None, max_steps=cfg.max_steps,
            # One version folder per launch: a resumed run adds logs/version_1 beside version_0.
            logger=loggers,
            callbacks=[checkpoints, _interrupt_at_batch_end(),
                       TQDMProgressBar(refresh_rate=10) if bar else _plain_progress_callback(show_progress)],
            enable_progress_bar=bar,
            log_every_n_steps=min(50, max(1, steps_per_epoch // 5)),
            limit_val_batches=None if data.has_validation else 0,
            num_sanity_val_steps=0,
            enable_model_summary=False,
        )
    except (MisconfigurationException, ValueError) as error:
        raise UserError(
            f"Lightning refuses accelerator {cfg.accelerator!r}, devices {cfg.devices!r}, strategy "
            f"{cfg.strategy!r}, precision {cfg.precision!r} here: {str(error).splitlines()[0]}"
        ) from None
    lock_out()  # everything above only read; a second writer is refused here, before the first write
    out.mkdir(parents=True, exist_ok=True)
    dump_yaml(cfg, out / CONFIG_YAML)
    (out / DATA_FINGERPRINT_TXT).write_text(open_dataset(cfg.data).manifest["fingerprint"] + "\n")
    try:
        with interrupt_at_safe_points():
            trainer.fit(module, datamodule=data, ckpt_path=ckpt_path)
    except SystemExit:
        if trainer.interrupted:  # Lightning exits 1 after Ctrl-C; crl commands exit 130 for it
            raise KeyboardInterrupt from None
        raise
    except OSError as error:  # a damaged chunk fails its Fletcher-32 checksum when read
        if error.errno in DISK_FULL_ERRNOS:
            raise
        raise damaged_data_error(cfg, error) from None

    metrics = {k: float(v) for k, v in trainer.callback_metrics.items() if torch.is_tensor(v) and v.numel() == 1}
    encoder_path = out / ENCODER_PT
    probe_result = None
    if trainer.is_global_zero:
        encoder, decoder = module.encoder.float().cpu(), module.decoder.float().cpu()
        metadata = EncoderMetadata(
            crl_version=crl.__version__, objective=cfg.objective, config=to_dict(cfg), loss=to_dict(loss),
            global_step=int(trainer.global_step), seed_streams=seeds.record(["pretrain"], cfg.seed),
            dataset=str(cfg.data), variants=list(data.train_set.variants),
            **world_record(data.train_set.sim_config), factory=module.hparams.encoder_factory,
        )
        save_encoder(encoder_path, encoder, decoder, metadata, spec=module.spec)
        if data.has_validation:  # linear probes fit on the training episodes, score on the held-out ones
            probe_set, probe_split, fit_set = data.val_set, "val", data.train_set
        else:
            probe_set, probe_split, fit_set = data.train_set, "train", None
        probe_result = probe_encoder(
            encoder, decoder, probe_set, out, str(encoder_path), probe_split,
            objective=cfg.objective, seed=pretrain_seed, fit_dataset=fit_set,
        )
        log_run_summary(trainer.loggers, cfg, metrics, probe_result, int(trainer.global_step))
    if cfg.wandb_project:
        from crl.integrations.wandb import finish_lightning_runs

        finish_lightning_runs(trainer.loggers)
    return PretrainResult(
        out=out, encoder_path=encoder_path,
        checkpoint_path=Path(checkpoints.last_model_path) if checkpoints.last_model_path else None,
        global_step=int(trainer.global_step), epochs=int(trainer.current_epoch), resumed_from=ckpt_path,
        metrics=metrics, probe=probe_result, is_global_zero=bool(trainer.is_global_zero),
    )


PROBE_METRICS = ("invariance_ratio", "intervention_distance", "random_distance", "shape_probe_accuracy",
                 "d_min_r2", "bearing_r2", "mean_abs_correlation")


def summary_metrics(metrics: dict[str, float], probe_result: ProbeResult | None) -> dict[str, float]:
    """The run's final numbers for the hparams tab: the last logged values and ``probe/*``."""
    summary = dict(metrics)
    if probe_result is not None:
        for name in PROBE_METRICS:
            value = getattr(probe_result, name)
            if value is not None:  # bearing needs samples with a goal in view
                summary[f"probe/{name}"] = float(value)
    return summary


def log_run_summary(loggers, cfg: PretrainConfig, metrics: dict[str, float], probe_result: ProbeResult | None,
                    step: int) -> None:
    """Every setting beside the final metrics, so runs compare in TensorBoard's hparams tab (and W&B's
    run summary). The CSV log keeps its per-step columns; probe.json has the probes."""
    from lightning.pytorch.loggers import CSVLogger, TensorBoardLogger

    from crl.hparams import write_hparams

    summary = summary_metrics(metrics, probe_result)
    probes = {name: value for name, value in summary.items() if name not in metrics}
    for logger in loggers:
        if isinstance(logger, TensorBoardLogger):  # the curves hold the rest: each point once, in one event file
            logger.hparams.update(to_dict(cfg))  # for its hparams.yaml
            logger.log_metrics(probes, step=step)
            write_hparams(logger.experiment, to_dict(cfg), summary, step)
            logger.experiment.close()
        elif not isinstance(logger, CSVLogger):
            logger.log_metrics(summary, step=step)
        logger.save()


def run_tensorboard_logger(out: Path):
    """Lightning's TensorBoard logger, but its writer stays open after fit (``finalize`` only flushes) for the run
    summary, which ``log_run_summary`` writes and closes: a closed writer opens a second event file when used."""
    from lightning.pytorch.loggers import TensorBoardLogger

    class RunTensorBoardLogger(TensorBoardLogger):
        def finalize(self, status: str) -> None:
            if self._experiment is not None:
                self.experiment.flush()
            if status == "success":
                self.save()

    # No placeholder hp_metric: the hparams tab gets the final metrics and probes.
    return RunTensorBoardLogger(out, name="tensorboard", default_hp_metric=False)
