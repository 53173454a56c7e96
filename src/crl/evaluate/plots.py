"""Matplotlib figures (PNG): trajectories in perspective and three views (figure 8), success
against UAV and obstacle counts (figure 7), extra distance and speed bars (figure 9), and
learning curves from finetune's CSV logs."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from crl.evaluate.report import FIRST_COLUMN, method_name

TRAJECTORIES_PNG = "trajectories.png"
DISTANCE_SPEED_PNG = "distance_speed.png"
SCALABILITY_PNG = "scalability.png"
LEARNING_CURVES_PNG = "learning_curves.png"


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return Path(path)


def plot_trajectories(trajectories: dict[str, dict[str, np.ndarray]], path: Path, title: str = "") -> Path:
    """One row per method: perspective, top (x-y), front (x-z) and side (y-z) views of one episode,
    one colour per UAV; starts are circles, goals stars, obstacles grey squares."""
    plt = _pyplot()
    labels = list(trajectories)
    fig = plt.figure(figsize=(16, 3.8 * len(labels)), dpi=90)
    for row, label in enumerate(labels):
        traj = trajectories[label]
        positions, flying = traj["positions"], traj["flying"]
        n = positions.shape[1]
        colours = plt.cm.tab20(np.arange(n) % 20)
        size = float(traj["obstacle_size"])
        axes = [fig.add_subplot(len(labels), 4, 4 * row + 1, projection="3d")]
        axes += [fig.add_subplot(len(labels), 4, 4 * row + c) for c in (2, 3, 4)]
        views = [None, (0, 1, "top: x-y"), (0, 2, "front: x-z"), (1, 2, "side: y-z")]
        for i in range(n):
            flown = positions[flying[:, i], i]
            axes[0].plot(*flown.T, color=colours[i], lw=1.2)
            axes[0].scatter(*traj["starts"][i], color=colours[i], marker="o", s=14)
            axes[0].scatter(*traj["goals"][i], color=colours[i], marker="*", s=40)
            for ax, (a, b, _) in zip(axes[1:], views[1:]):
                ax.plot(flown[:, a], flown[:, b], color=colours[i], lw=1.2)
                ax.plot(traj["starts"][i, a], traj["starts"][i, b], "o", color=colours[i], ms=4)
                ax.plot(traj["goals"][i, a], traj["goals"][i, b], "*", color=colours[i], ms=8)
        obstacles = traj["obstacle_positions"]
        if len(obstacles):
            axes[0].scatter(*obstacles.T, color="grey", marker="s", s=120 * size, alpha=0.6)
            for ax, (a, b, _) in zip(axes[1:], views[1:]):
                for centre in obstacles:
                    ax.add_patch(plt.Rectangle((centre[a] - size / 2, centre[b] - size / 2), size, size,
                                               color="grey", alpha=0.6))
        axes[0].set_title(f"{method_name(label)}: perspective", fontsize=9)
        axes[0].set_xlabel("x (m)")
        axes[0].set_ylabel("y (m)")
        axes[0].set_zlabel("z (m)")
        for ax, (a, b, name) in zip(axes[1:], views[1:]):
            ax.set_title(f"{method_name(label)}: {name}", fontsize=9)
            ax.set_xlabel("xyz"[a] + " (m)")
            ax.set_ylabel("xyz"[b] + " (m)")
            ax.set_aspect("equal", adjustable="datalim")
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def plot_distance_speed(doc: dict, path: Path) -> Path:
    """Figure 9: extra distance and average velocity per scenario, one bar per method (mean, std whisker)."""
    plt = _pyplot()
    labels, scenarios = doc["labels"], doc["scenarios"]
    fig, axes = plt.subplots(1, 2, figsize=(max(8, 1.4 * len(scenarios) * 2), 3.8), dpi=90)
    x = np.arange(len(scenarios))
    width = 0.8 / len(labels)
    for ax, metric, unit in zip(axes, ("extra_distance", "avg_velocity"), ("Extra distance (m)", "Average velocity (m/s)")):
        for m, label in enumerate(labels):
            stats = [s["results"][label][metric] for s in scenarios]
            means = np.array([s["mean"] for s in stats], dtype=float)
            stds = np.array([s["std"] for s in stats], dtype=float)
            ax.bar(x + (m - (len(labels) - 1) / 2) * width, np.nan_to_num(means), width, yerr=np.nan_to_num(stds),
                   capsize=2, label=method_name(label))
        ax.set_xticks(x, [s["label"] for s in scenarios], rotation=30 if len(scenarios) > 4 else 0, fontsize=8)
        ax.set_ylabel(unit)
        ax.set_xlabel(FIRST_COLUMN[doc["suite"]])
    axes[0].legend(fontsize=8)
    fig.suptitle("Successful trials: mean, std whiskers", fontsize=9)
    return _save(fig, path)


def plot_scalability(docs: list[dict], path: Path) -> Path:
    """Figure 7: success rate against the number of UAVs and of obstacles, one line per method,
    the bootstrap interval as a band."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(docs), figsize=(5 * len(docs), 3.8), dpi=90, squeeze=False)
    for ax, doc in zip(axes[0], docs):
        counts = [s["count"] for s in doc["scenarios"]]
        for label in doc["labels"]:
            stats = [s["results"][label]["success_rate"] for s in doc["scenarios"]]
            mean = 100 * np.array([s["mean"] for s in stats], dtype=float)
            low = 100 * np.array([s["ci_low"] for s in stats], dtype=float)
            high = 100 * np.array([s["ci_high"] for s in stats], dtype=float)
            line, = ax.plot(counts, mean, "o-", label=method_name(label))
            ax.fill_between(counts, low, high, color=line.get_color(), alpha=0.15)
        ax.set_xlabel({"scale-uavs": "Number of UAVs", "scale-obstacles": "Number of obstacles"}.get(
            doc["suite"], FIRST_COLUMN[doc["suite"]]))
        ax.set_ylabel("Success rate (%)")
        ax.set_ylim(-2, 102)
        ax.set_xticks(counts)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    return _save(fig, path)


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
    from crl.errors import UserError

    source = Path(source)
    if source.is_file():
        if source.suffix.lower() != ".csv":
            raise UserError(f"learning curves: {str(source)!r} is not a CSV log; give a finetune run folder or its "
                            "metrics.csv")
        return source
    if (source / "metrics.csv").is_file():  # a finetune run folder
        return source / "metrics.csv"
    logs = sorted(source.rglob("*.csv"), key=lambda p: p.stat().st_mtime) if source.is_dir() else []
    if not logs:
        raise UserError(f"learning curves: {str(source)!r} is not a CSV log nor a folder holding one")
    return logs[-1]


def read_logs(sources: list[str | Path]) -> list[dict[str, np.ndarray]]:
    """The logs behind ``--learning-curves``; one that is missing, not CSV or holds no numbers is a UserError."""
    from crl.errors import UserError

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


CURVE_X = ("episode", "step", "global_step", "epoch")
CURVE_Y = ("success_rate", "return", "critic", "actor")  # columns of finetune's metrics.csv
CURVE_WINDOW = 10  # episodes in the moving mean drawn over each noisy per-episode curve


def plot_learning_curves(sources: list[str | Path], path: Path, labels: list[str] | None = None) -> Path:
    """One panel per logged quantity (success, return, losses) over episodes, one line per run:
    each episode as a dot and the moving mean of ``CURVE_WINDOW`` episodes as the line."""
    logs = read_logs(sources)
    plt = _pyplot()
    labels = labels or [Path(s).name for s in sources]
    present = [y for y in CURVE_Y if any(y in log for log in logs)]
    if not present:  # some other log: plot whatever it holds
        present = sorted({k for log in logs for k in log if k not in CURVE_X})[:4]
    fig, axes = plt.subplots(1, max(1, len(present)), figsize=(4.5 * max(1, len(present)), 3.5), dpi=90,
                             squeeze=False)
    for ax, quantity in zip(axes[0], present):
        for log, label in zip(logs, labels):
            if quantity not in log:
                continue
            x_name = next((x for x in CURVE_X if x in log), None)
            y = log[quantity]
            x = log[x_name] if x_name else np.arange(len(y))
            keep = np.isfinite(y) & np.isfinite(x)
            x, y = x[keep], y[keep]
            smooth = np.array([y[max(0, i - CURVE_WINDOW + 1): i + 1].mean() for i in range(len(y))])
            line, = ax.plot(x, smooth, label=method_name(label), lw=1.4)
            ax.plot(x, y, ".", color=line.get_color(), alpha=0.25, ms=3)
            ax.set_xlabel(x_name or "row")
        ax.set_title(quantity.replace("_", " "), fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    return _save(fig, path)


def suite_plots(doc: dict, trajectories: dict, out: Path) -> list[Path]:
    """The figures of one suite's evaluation, written into ``out``."""
    written = []
    if trajectories:
        title = f"{doc['suite']}: {doc['trajectory_scenario']}, episode 0 of seed 0"
        written.append(plot_trajectories(trajectories, out / TRAJECTORIES_PNG, title))
    written.append(plot_distance_speed(doc, out / DISTANCE_SPEED_PNG))
    if doc["suite"].startswith("scale"):
        written.append(plot_scalability([doc], out / SCALABILITY_PNG))
    return written
