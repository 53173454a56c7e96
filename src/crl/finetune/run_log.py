"""A finetune run's logs: ``metrics.csv`` (one row per episode), ``evaluations.csv``, TensorBoard
and, with ``wandb_project``, Weights & Biases.

Curves are indexed by environment steps: ``uav_steps``, the transitions every UAV has taken so
far, which is what Stable-Baselines3 counts as ``num_timesteps`` over a SuperSuit vector env with
one sub-env per UAV, so finetune's curves overlay SB3's and CleanRL's. The episode stays a column.
TensorBoard and W&B tags take SB3's names where a column means the same thing (``SB3_TAGS``:
``rollout/ep_rew_mean``, ``train/critic_loss``, ...), and SB3's groups for the rest
(``rollout/collision_rate``, ``train/q``, ``time/updates_per_s``); ``metrics.csv`` keeps crl's
column names, which every reader of it uses. A new run's event file holds the hparams tab too.

The loss columns come from the registries: SAC's own, the representation total, every
registered pretraining loss term and every finetune method's extra columns, so a new term or
method is never silently missing from ``metrics.csv``.
"""

from __future__ import annotations

import csv
import math
from collections import deque
from pathlib import Path

from crl.checksums import verify_checksum
from crl.errors import csv_number
from crl.files import atomic_path
from crl.finetune.algorithms import ALGORITHMS
from crl.finetune.methods import METHODS
from crl.hparams import write_hparams
from crl.pretrain.losses import LOSS_TERMS
from crl.run_files import EVALUATIONS_CSV, METRICS_CSV, TENSORBOARD_DIR

SAC_COLUMNS = ("critic", "q", "actor", "alpha_loss", "alpha", "entropy")
STEP = "uav_steps"
"""The index of every curve (TensorBoard's global step, W&B's step): environment steps of all UAVs."""
EPISODE_COLUMNS = (STEP, "episode", "reset_seed", "updates", "seconds", "return", "success_rate", "collision_rate",
                   "timeout_rate", "episode_steps", "random_actions", "uav_steps_per_s", "updates_per_s")
EVALUATION_COLUMNS = (STEP, "episode", "validation_episode", "reset_seed", "shape", "weather", "success_rate",
                      "collision_rate", "timeout_rate", "return")
"""One row per validation episode; ``episode`` is the number of training episodes before that validation."""
SB3_EPISODES = 100
"""SB3's ``rollout/ep_rew_mean`` is the mean return of the last 100 (UAV) episodes; crl logs the mean over the last
``ceil(100 / num_uavs)`` world episodes (104 UAV episodes at 8 UAVs), exact across a resume, not one episode's."""
SB3_TAGS = {"return": "rollout/ep_rew_mean", "success_rate": "rollout/success_rate", "updates": "train/n_updates",
            "critic": "train/critic_loss", "actor": "train/actor_loss", "alpha": "train/ent_coef",
            "alpha_loss": "train/ent_coef_loss"}
"""Columns logged under the SB3 tag that means the same (SAC's ``train/*``, off-policy algorithms' ``rollout/*``).
Not mapped, as they differ: ``episode_steps`` counts the world's steps (SB3's ``ep_len_mean`` one UAV's),
``uav_steps_per_s`` the rollout alone (SB3's ``time/fps`` includes training), ``episode`` world episodes."""
ROLLOUT_COLUMNS = ("return", "success_rate", "collision_rate", "timeout_rate", "episode_steps")
TIME_COLUMNS = ("episode", "uav_steps_per_s", "updates_per_s")
LOGGED_EPISODE_COLUMNS = ROLLOUT_COLUMNS + ("updates",) + TIME_COLUMNS
EVALUATION_TAGS = {"return": "eval/mean_reward", "success_rate": "eval/success_rate",
                   "collision_rate": "eval/collision_rate"}
"""Means over one validation's episodes, under SB3's ``EvalCallback`` names where it has them."""
HPARAMS_METRICS = ("eval/success_rate", "eval/mean_reward", "rollout/success_rate", "rollout/ep_rew_mean")
"""The curves the hparams tab shows beside the settings (their newest values)."""


def tag(column: str) -> str:
    """The TensorBoard and W&B tag of a ``metrics.csv`` column."""
    if column in SB3_TAGS:
        return SB3_TAGS[column]
    group = "rollout" if column in ROLLOUT_COLUMNS else "time" if column in TIME_COLUMNS else "train"
    return f"{group}/{column}"


def loss_columns() -> tuple[str, ...]:
    """Every loss an update may report, in a fixed order (registration order of terms and methods)."""
    extra = tuple(column for _, method in METHODS.items() for column in method.log_columns)
    extra += tuple(column for _, algorithm in ALGORITHMS.items() for column in algorithm.log_columns)
    return SAC_COLUMNS + ("representation",) + LOSS_TERMS.names() + extra


def metric_columns() -> tuple[str, ...]:
    return EPISODE_COLUMNS + loss_columns()


def read_csv(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))


def rows_until(path: Path, episode: int, numbers: tuple[str, ...] = ()) -> list[dict]:
    """The rows of a run's log up to ``episode`` (a resume drops what was logged after its checkpoint), checked to
    hold a number as their ``episode`` and ``numbers``: a cell that does not is one line naming the file and row."""
    kept, source = [], repr(str(path))
    for number, row in enumerate(read_csv(path), start=1):
        if csv_number(row, "episode", int, source, number, number + 1) <= episode:
            for column in numbers:
                csv_number(row, column, float, source, number, number + 1)
            kept.append(row)
    return kept


class RunLog:
    """metrics.csv, evaluations.csv and TensorBoard; a resumed run drops rows after its checkpoint."""

    def __init__(self, out: Path, resume_episode: int | None, resume_step: int = 0, wandb_run=None,
                 settings: dict | None = None, num_uavs: int = 1):
        """``resume_step``: the checkpoint's ``uav_steps``; TensorBoard drops what was logged after it.
        ``wandb_run``: a started W&B run that gets every row too (``crl.integrations.wandb``).
        ``settings``: the run's config for the hparams tab, written once when the run starts."""
        from torch.utils.tensorboard import SummaryWriter  # tensorboard only where a run logs

        self.metric_columns, self.loss_columns = metric_columns(), loss_columns()
        self.metrics_path, self.evaluations_path = out / METRICS_CSV, out / EVALUATIONS_CSV
        self.recent_returns: deque[float] = deque(maxlen=math.ceil(SB3_EPISODES / max(1, num_uavs)))
        logs = ((self.metrics_path, self.metric_columns, ("return",)), (self.evaluations_path, EVALUATION_COLUMNS, ()))
        if resume_episode is not None:  # RUN:best selects by it: a damaged one must not be rewritten as whole
            verify_checksum(self.evaluations_path, EVALUATIONS_CSV, "start a new run in another --out")
        kept = {path: [] if resume_episode is None else rows_until(path, resume_episode, numbers)
                for path, _, numbers in logs}
        # the window SB3's ep_rew_mean averages over goes on where it was
        self.recent_returns.extend(float(row["return"]) for row in kept[self.metrics_path])
        self.evaluation_rows = kept[self.evaluations_path]
        for path, columns, _ in logs:  # both read (and checked) before either is rewritten
            self._rewrite(path, columns, kept[path])
        purge = None if resume_episode is None else resume_step + 1
        self.tensorboard = SummaryWriter(str(out / TENSORBOARD_DIR), purge_step=purge)
        if settings is not None and resume_episode is None:  # a resumed run's first event file has it
            write_hparams(self.tensorboard, settings, HPARAMS_METRICS)
        self.wandb_run = wandb_run

    def _rewrite(self, path: Path, columns, rows: list[dict]) -> None:
        """A new file put in place, never one opened through a link: a symlink there is replaced, and the file it
        pointed at (crl did not write it) is left as it was. evaluations.csv gets its sha256 sidecar: ``RUN:best``
        selects by it, so a flipped digit must not pick another policy unseen."""
        with atomic_path(path, checksum=path == self.evaluations_path) as temporary, \
                temporary.open("w", newline="") as handle:
            writer = csv.DictWriter(handle, fieldnames=columns, extrasaction="ignore")
            writer.writeheader()
            writer.writerows(rows)

    def _append(self, path: Path, columns, row: dict) -> None:
        with path.open("a", newline="") as handle:
            csv.DictWriter(handle, fieldnames=columns).writerow({k: row.get(k, "") for k in columns})

    def episode(self, row: dict) -> None:
        self._append(self.metrics_path, self.metric_columns, row)
        self.recent_returns.append(float(row["return"]))
        scalars = {tag(key): row[key] for key in LOGGED_EPISODE_COLUMNS}
        scalars[tag("return")] = sum(self.recent_returns) / len(self.recent_returns)  # SB3's meaning (SB3_EPISODES)
        scalars.update({tag(key): row[key] for key in self.loss_columns if row.get(key, "") != ""})
        self._scalars(scalars, int(row[STEP]))

    def evaluation(self, rows: list[dict]) -> None:
        self.evaluation_rows += [{k: row.get(k, "") for k in EVALUATION_COLUMNS} for row in rows]
        self._rewrite(self.evaluations_path, EVALUATION_COLUMNS, self.evaluation_rows)  # a few rows per validation
        self._scalars({name: sum(r[key] for r in rows) / len(rows) for key, name in EVALUATION_TAGS.items()},
                      int(rows[0][STEP]))

    def _scalars(self, scalars: dict, step: int) -> None:
        for key, value in scalars.items():
            self.tensorboard.add_scalar(key, value, step)
        if self.wandb_run is not None:
            self.wandb_run.log(scalars, step=step)

    def close(self) -> None:
        self.tensorboard.flush()
        self.tensorboard.close()
        if self.wandb_run is not None:
            self.wandb_run.finish()
