"""Learning curves from training logs (finetune's ``metrics.csv``, Lightning's CSV logs): the one plotter.

Finetune draws each run's ``learning_curve.png`` with it, ``crl evaluate --learning-curves`` and
the reproduce report draw several runs together (``crl.evaluate.plots`` names the methods).
"""

from __future__ import annotations

import csv
from collections.abc import Callable
from pathlib import Path

import numpy as np

from crl.errors import UserError
from crl.run_files import EVALUATIONS_CSV, METRICS_CSV


def pyplot():
    import matplotlib  # matplotlib only where a figure is drawn

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: Path, tight: bool = True) -> Path:
    """``tight=False`` for a figure that has set its own margins (tight_layout measures every tick label first)."""
    import matplotlib.pyplot as plt

    if tight:
        fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return Path(path)


def read_log(path: Path) -> dict[str, np.ndarray]:
    """Numeric columns of a CSV log (empty cells, as Lightning's CSVLogger leaves them, are NaN)."""
    with Path(path).open(newline="") as f:
        rows = list(csv.DictReader(f))
    columns: dict[str, list[float]] = {}
    for row in rows:
        for key, value in row.items():
            try:
                columns.setdefault(key, []).append(float(value) if value not in ("", None) else np.nan)
            except ValueError:
                columns.setdefault(key, []).append(np.nan)
    return {k: np.array(v) for k, v in columns.items() if np.isfinite(np.array(v)).any()}


def find_log(source: str | Path) -> Path:
    """A CSV log itself, or the newest ``*.csv`` under a run folder."""
    source = Path(source)
    if source.is_file():
        if source.suffix.lower() != ".csv":
            raise UserError(f"learning curves: {str(source)!r} is not a CSV log; give a finetune run folder or its "
                            "metrics.csv")
        return source
    if (source / METRICS_CSV).is_file():  # a finetune run folder
        return source / METRICS_CSV
    logs = sorted(source.rglob("*.csv"), key=lambda p: p.stat().st_mtime) if source.is_dir() else []
    if not logs:
        raise UserError(f"learning curves: {str(source)!r} is not a CSV log nor a folder holding one")
    return logs[-1]


def read_logs(sources: list[str | Path]) -> list[dict[str, np.ndarray]]:
    """The logs behind ``--learning-curves``; one that is missing, not CSV or holds no numbers is a UserError."""
    logs = []
    for source in sources:
        path = find_log(source)
        try:
            log = read_log(path)
        except (UnicodeDecodeError, csv.Error) as error:
            raise UserError(f"learning curves: {str(path)!r} can't be read as CSV ({error})") from None
        if not log:
            raise UserError(f"learning curves: {str(path)!r} holds no numeric columns to plot")
        logs.append(log)
    return logs


CURVE_X = ("uav_steps", "episode", "step", "global_step", "epoch")
"""The x axis, first found: a finetune log's environment steps (UAV-steps, SB3's ``total_timesteps`` axis, so
that curves of runs with different episode lengths or fleet sizes overlay), else its episodes or a step count."""
CURVE_Y = ("success_rate", "return", "critic", "actor")  # columns of finetune's metrics.csv
CURVE_WINDOW = 10  # episodes in the moving mean drawn over each noisy per-episode curve


def moving_mean(y: np.ndarray, window: int = CURVE_WINDOW) -> np.ndarray:
    """The mean of each value and the ``window - 1`` before it (fewer at the start)."""
    totals = np.concatenate([[0.0], np.cumsum(y)])
    ends = np.arange(1, len(y) + 1)
    starts = np.maximum(0, ends - window)
    return (totals[ends] - totals[starts]) / (ends - starts)


def _curve(log: dict[str, np.ndarray], quantity: str) -> tuple[str | None, np.ndarray, np.ndarray]:
    x_name = next((x for x in CURVE_X if x in log), None)
    y = log[quantity]
    x = log[x_name] if x_name else np.arange(len(y), dtype=float)
    keep = np.isfinite(y) & np.isfinite(x)
    return x_name, x[keep], y[keep]


def _thousands(ax) -> None:
    """x ticks as 20k rather than 20000, so that they never run into each other."""
    from matplotlib.ticker import FuncFormatter, MaxNLocator

    ax.xaxis.set_major_locator(MaxNLocator(5))
    ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v / 1000:g}k" if abs(v) >= 1000 else f"{v:g}"))


def mean_band(runs: np.ndarray, resamples: int = 1000, confidence: float = 0.95, seed: int = 0):
    """Percentile bootstrap interval, runs resampled, of the mean curve of ``runs`` ``[runs, points]``: the
    interval across runs that rliable draws around an aggregate learning curve."""
    rng = np.random.default_rng(seed)
    means = runs[rng.integers(0, len(runs), size=(resamples, len(runs)))].mean(axis=1)
    tail = 100 * (1 - confidence) / 2
    return np.percentile(means, tail, axis=0), np.percentile(means, 100 - tail, axis=0)


def plot_learning_curves(sources: list[str | Path], path: Path, labels: list[str] | None = None,
                         name: Callable[[str], str] = str, groups: list[str] | None = None) -> Path:
    """One panel per logged quantity (success, return, losses) over environment steps.

    Without ``groups``, one line per run: each episode as a dot, the moving mean of ``CURVE_WINDOW`` episodes as
    the line, and a finetune run's greedy evaluations (``evaluations.csv``) as circles on its success panel. With
    ``groups`` (one per source: the run's arm), one colour per group: each run's moving mean thin, the group's mean
    over its runs bold (on the steps all its runs reached) in its 95 % bootstrap band across runs, and one legend
    entry per group. ``name`` turns a label
    or a group into the legend's text."""
    logs = read_logs(sources)
    plt = pyplot()
    labels = labels or [Path(s).name for s in sources]
    evaluations = {label: read_log(Path(s) / EVALUATIONS_CSV) for s, label in zip(sources, labels)
                   if (Path(s) / EVALUATIONS_CSV).is_file()}
    present = [y for y in CURVE_Y if any(y in log for log in logs)]
    if not present:  # some other log: plot whatever it holds
        present = sorted({k for log in logs for k in log if k not in CURVE_X})[:4]
    fig, axes = plt.subplots(1, max(1, len(present)), figsize=(4.5 * max(1, len(present)), 3.8), dpi=90,
                             squeeze=False)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    order = list(dict.fromkeys(groups)) if groups else []
    for ax, quantity in zip(axes[0], present):
        x_name = None
        if groups:
            for index, group in enumerate(order):
                colour = colours[index % len(colours)]
                curves = [_curve(log, quantity) for log, g in zip(logs, groups) if g == group and quantity in log]
                for _, x, y in curves:
                    ax.plot(x, moving_mean(y), color=colour, lw=0.7, alpha=0.35)
                if curves:
                    end = min(x[-1] for _, x, _ in curves if len(x))
                    grid = np.linspace(max(x[0] for _, x, _ in curves if len(x)), end, 200)
                    runs = np.array([np.interp(grid, x, moving_mean(y)) for _, x, y in curves])
                    ax.plot(grid, runs.mean(axis=0), color=colour, lw=2.2, label=f"{name(group)} ({len(curves)} runs)")
                    if len(curves) >= 2:
                        ax.fill_between(grid, *mean_band(runs), color=colour, alpha=0.15, lw=0)
        else:
            for log, label in zip(logs, labels):
                if quantity not in log:
                    continue
                x_name, x, y = _curve(log, quantity)
                line, = ax.plot(x, moving_mean(y), label=name(label), lw=1.4)
                ax.plot(x, y, ".", color=line.get_color(), alpha=0.25, ms=3)
                greedy = evaluations.get(label, {})
                if quantity in greedy and x_name in greedy:
                    ax.plot(greedy[x_name], greedy[quantity], "o", color=line.get_color(), mfc="none",
                            label=f"{name(label)}: greedy evaluation")
        ax.set_xlabel(x_name or "row")
        ax.set_title(quantity.replace("_", " "), fontsize=9)
        ax.grid(alpha=0.3)
        _thousands(ax)
    handles, legend_labels = axes[0][0].get_legend_handles_labels()
    if groups:  # one legend for the figure: the groups are the same in every panel
        fig.legend(handles, legend_labels, loc="lower center", ncol=min(4, len(order)), fontsize=8, frameon=False)
        fig.tight_layout(rect=(0, 0.12, 1, 1))
        return save_figure(fig, path, tight=False)
    for ax in axes[0]:
        ax.legend(fontsize=8)
    return save_figure(fig, path)
