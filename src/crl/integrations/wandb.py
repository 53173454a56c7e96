"""Weights & Biases, off unless a config names a ``wandb_project`` (extra ``crl[wandb]``).

Runs are written under the run folder (``out/wandb/``); ``WANDB_MODE=offline`` keeps them there
for a later ``wandb sync``. A config's ``wandb_group`` puts the run in a W&B group (a study's arm).
"""

from __future__ import annotations

from pathlib import Path

from crl.errors import UserError

RUN_ID_FILE = "wandb_run_id"
"""Beside a finetune run's checkpoints: the W&B run a ``--resume`` continues."""


def require_wandb():
    """The ``wandb`` module, or a one-line UserError naming the extra."""
    try:
        import wandb
    except ImportError:
        raise UserError("wandb_project is set but wandb is not installed: pip install 'crl[wandb]' "
                        "(or leave wandb_project unset)") from None
    return wandb


def lightning_logger(project: str, out: Path, config: dict, group: str | None = None):
    """Lightning's WandbLogger for ``crl pretrain``, named after the run folder, in W&B group ``group``."""
    require_wandb()
    from lightning.pytorch.loggers import WandbLogger

    return WandbLogger(project=project, name=out.name, save_dir=str(out), config=config, group=group)


def finish_lightning_runs(loggers) -> None:
    """Close the W&B runs of a finished ``pretrain``: Lightning leaves them open until the process
    exits, so a later run in the same process would log into this one."""
    from lightning.pytorch.loggers import WandbLogger

    for logger in loggers:
        if isinstance(logger, WandbLogger):
            logger.experiment.finish()


def start_run(project: str, out: Path, config: dict, resume: bool, group: str | None = None):
    """A wandb run for ``crl finetune`` in W&B group ``group`` (a study's arm); a resumed finetune continues the
    same run id."""
    wandb = require_wandb()
    id_file = out / RUN_ID_FILE
    run_id = id_file.read_text().strip() if resume and id_file.is_file() else None
    run = wandb.init(project=project, name=out.name, dir=str(out), config=config, group=group, id=run_id,
                     resume="allow" if run_id else None)
    id_file.write_text(run.id + "\n")
    return run
