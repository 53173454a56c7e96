"""TensorBoard's hparams tab for a run, written into the run's own event file.

``SummaryWriter.add_hparams`` opens a second event file in a sub-folder and logs the metrics
again there; Lightning's ``log_hyperparams`` logs them again too. Here only the three hparams
summaries are written, naming the metrics by tag: the tab reads each one's newest value from the
run's curves, so a run keeps one event file and every point once (finetune and pretrain share this).
"""

from __future__ import annotations

from collections.abc import Iterable


def flat_settings(config: dict, prefix: str = "") -> dict[str, int | float | str | bool]:
    """``{"sim/num_uavs": 8, ...}``: nested settings flattened; lists and None as text (the tab takes scalars)."""
    flat: dict[str, int | float | str | bool] = {}
    for key, value in config.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            flat.update(flat_settings(value, f"{name}/"))
        elif isinstance(value, (bool, int, float, str)):
            flat[name] = value
        else:
            flat[name] = str(value)
    return flat


def write_hparams(writer, config: dict, metric_tags: Iterable[str], step: int = 0) -> None:
    """The hparams tab of the run ``writer`` (a ``SummaryWriter``) logs: ``config``'s settings
    beside ``metric_tags``."""
    from torch.utils.tensorboard.summary import hparams

    summaries = hparams(flat_settings(config), dict.fromkeys(metric_tags, 0.0))
    file_writer = writer._get_file_writer()  # the run's own file, as Lightning does; add_hparams makes another
    for summary in summaries:
        file_writer.add_summary(summary, step)
