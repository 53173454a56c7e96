"""Matplotlib figures (PNG): trajectories in perspective and three views (figure 8), success
against UAV and obstacle counts (figure 7), extra distance and speed bars (figure 9), and
learning curves from finetune's CSV logs."""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np

from crl import learning_curves
from crl.evaluate.tables import first_column, method_name
from crl.learning_curves import pyplot, save_figure
from crl.sim.geometry import to_world
from crl.sim.shapes import SHAPES, Shape

TRAJECTORIES_PNG = "trajectories.png"
DISTANCE_SPEED_PNG = "distance_speed.png"
SCALABILITY_PNG = "scalability.png"
LEARNING_CURVES_PNG = "learning_curves.png"


def trajectory_obstacles(trajectory: dict[str, np.ndarray]) -> list[tuple[Shape, np.ndarray, float]]:
    """(shape, centre, yaw) of each obstacle of a recorded episode, at the size it was flown. Trajectories written
    before shapes, sizes or yaws were recorded read as cubes, of the one ``obstacle_size``, unturned."""
    centres = trajectory["obstacle_positions"]
    names = trajectory.get("obstacle_shapes", np.full(len(centres), "cube"))
    sizes = trajectory["obstacle_sizes"] if "obstacle_sizes" in trajectory \
        else np.full(len(centres), float(trajectory["obstacle_size"]))
    yaws = trajectory.get("obstacle_yaws", np.zeros(len(centres)))
    return [(SHAPES.get(str(name))(float(size)), centre, float(yaw))
            for name, size, centre, yaw in zip(names, sizes, centres, yaws)]


def plot_trajectories(trajectories: dict[str, dict[str, np.ndarray]], path: Path, title: str = "") -> Path:
    """One row per method: perspective, top (x-y), front (x-z) and side (y-z) views of one episode,
    one colour per UAV; starts are circles, goals stars, obstacles grey in their true shape and yaw (the
    simulator's own surface, ``Shape.surface``; its silhouette in each view, ``Shape.outline``)."""
    plt = pyplot()
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    labels = list(trajectories)
    fig = plt.figure(figsize=(16, 3.8 * len(labels)), dpi=90)
    for row, label in enumerate(labels):
        traj = trajectories[label]
        positions, flying = traj["positions"], traj["flying"]
        n = positions.shape[1]
        colours = plt.cm.tab20(np.arange(n) % 20)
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
        for shape, centre, yaw in trajectory_obstacles(traj):
            vertices, triangles = shape.surface()
            axes[0].add_collection3d(Poly3DCollection(to_world(vertices, centre, yaw)[triangles], facecolors="grey",
                                                      edgecolor="none", alpha=0.35, shade=True))
            for ax, (a, b, _) in zip(axes[1:], views[1:]):
                ax.add_patch(plt.Polygon(shape.outline(centre, yaw, (a, b)), closed=True, color="grey", alpha=0.6))
        axes[0].set_title(f"{method_name(label)}: perspective", fontsize=9)
        axes[0].set_xlabel("x (m)")
        axes[0].set_ylabel("y (m)")
        axes[0].set_zlabel("z (m)")
        for ax, (a, b, name) in zip(axes[1:], views[1:]):
            ax.set_title(f"{method_name(label)}: {name}", fontsize=9)
            ax.set_xlabel("xyz"[a] + " (m)")
            ax.set_ylabel("xyz"[b] + " (m)")
            ax.set_aspect("equal", adjustable="datalim")
    # Margins set in inches, not measured: tight_layout took a quarter of the figure's time (3-D axes among them).
    inches = fig.get_figheight()
    if title:
        fig.suptitle(title, y=1 - 0.1 / inches, va="top")
    fig.subplots_adjust(left=0.05, right=0.98, bottom=0.6 / inches, top=1 - 0.75 / inches, wspace=0.35, hspace=0.45)
    return save_figure(fig, path, tight=False)


def plot_distance_speed(doc: dict, path: Path) -> Path:
    """Figure 9: extra distance and average velocity per scenario, one bar per method (mean, std whisker)."""
    plt = pyplot()
    labels, scenarios = doc["labels"], doc["scenarios"]
    fig, axes = plt.subplots(1, 2, figsize=(max(8, 1.4 * len(scenarios) * 2), 3.8), dpi=90)
    x = np.arange(len(scenarios))
    width = 0.8 / len(labels)
    for ax, metric, unit in zip(axes, ("extra_distance", "avg_velocity"),
                                ("Extra distance (m)", "Average velocity (m/s)")):
        for m, label in enumerate(labels):
            stats = [s["results"][label][metric] for s in scenarios]
            means = np.array([s["mean"] for s in stats], dtype=float)
            stds = np.array([s["std"] for s in stats], dtype=float)
            ax.bar(x + (m - (len(labels) - 1) / 2) * width, np.nan_to_num(means), width, yerr=np.nan_to_num(stds),
                   capsize=2, label=method_name(label))
        ax.set_xticks(x, [s["label"] for s in scenarios], rotation=30 if len(scenarios) > 4 else 0, fontsize=8)
        ax.set_ylabel(unit)
        ax.set_xlabel(first_column(doc["suite"]))
    axes[0].legend(fontsize=8)
    fig.suptitle("Successful trials: mean, std whiskers", fontsize=9)
    return save_figure(fig, path)


def plot_scalability(docs: list[dict], path: Path) -> Path:
    """Figure 7: success rate against the number of UAVs and of obstacles, one line per method,
    the bootstrap interval as a band."""
    plt = pyplot()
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
            doc["suite"], first_column(doc["suite"])))
        ax.set_ylabel("Success rate (%)")
        ax.set_ylim(-2, 102)
        ax.set_xticks(counts)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    return save_figure(fig, path)


ANSWER_PNG = "answer.png"
ANSWER_SCENES = (("sr_cube", "cube (seen)"), ("sr_sphere", "sphere (seen)"), ("sr_unseen", "unseen shapes"))
ANCHOR_STYLES = {"oracle": ("tab:green", "-"), "scripted": ("tab:olive", "--"), "random": ("tab:gray", "-."),
                 "control": ("tab:red", ":"), "seeker": ("black", ":")}
"""Reference lines of the answer figure, upper anchors first."""


def plot_study_answer(result: dict, path: Path, title: str = "") -> Path:
    """The study's answer at a glance: per scene, each run's success rate as a dot per arm, the arm's mean with its
    crossed 95 % interval (runs and layouts resampled), and the anchors' means as reference lines (``result``:
    one ``between_runs.study`` result)."""
    plt = pyplot()
    arms = list(result["arms"])
    scenes = [(key, name) for key, name in ANSWER_SCENES if all(key in a for a in result["arms"].values())]
    anchors = {role: row for role, row in result.get("anchors", {}).get("rows", {}).items() if role in ANCHOR_STYLES}
    fig, axes = plt.subplots(1, len(scenes), figsize=(3.2 * len(scenes) + 1.2, 4.2), dpi=90, sharey=True,
                             squeeze=False)
    colours = plt.cm.tab10(np.arange(len(arms)) % 10)
    for ax, (key, name) in zip(axes[0], scenes):
        for x, (arm, colour) in enumerate(zip(arms, colours)):
            runs = [100 * r[key] for r in result["per_run"] if r["arm"] == arm and key in r]
            offsets = np.linspace(-0.15, 0.15, len(runs)) if len(runs) > 1 else np.zeros(len(runs))
            ax.scatter(x + offsets, runs, s=14, color=colour, alpha=0.55, zorder=2)
            e = result["arms"][arm][key]
            ax.errorbar([x + 0.32], [100 * e["value"]], yerr=[[100 * (e["value"] - e["low"])],
                                                            [100 * (e["high"] - e["value"])]],
                        fmt="o", color=colour, ms=7, capsize=4, lw=2, zorder=3)
        for role in ANCHOR_STYLES:
            if role in anchors and key in anchors[role]:
                colour, style = ANCHOR_STYLES[role]
                ax.axhline(100 * anchors[role][key]["value"], color=colour, ls=style, lw=1.3, zorder=1,
                           label=f"{role} ({anchors[role]['runs']} run{'s' if anchors[role]['runs'] > 1 else ''})")
        ax.set_xticks(np.arange(len(arms)) + 0.1, [textwrap.fill(method_name(a), 16) for a in arms], fontsize=8)
        ax.set_xlim(-0.6, len(arms) - 0.3)
        ax.set_title(name, fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    axes[0][0].set_ylabel("Success rate (%)")
    axes[0][0].set_ylim(-2, 102)
    handles, labels = axes[0][0].get_legend_handles_labels()
    if handles:  # one legend for the reference lines, beside the panels, so it covers no data
        fig.legend(handles, labels, loc="center right", fontsize=8, title="anchors", title_fontsize=8)
    fig.suptitle(title or "Success rate per run (dots) and per arm (mean, crossed 95% interval)", fontsize=10)
    fig.tight_layout(rect=(0, 0, 1 - 1.3 / fig.get_figwidth(), 1))
    return save_figure(fig, path, tight=False)


PROFILES_PNG = "performance_profiles.png"


def plot_performance_profiles(summary: dict, path: Path) -> Path:
    """rliable's performance profiles (``between_runs.rliable_summary``): per arm, the share of runs x scenes whose
    success rate exceeds each threshold, with its stratified bootstrap band."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.0, 4.0), dpi=90)
    taus = 100 * np.asarray(summary["taus"])
    for arm, entry in summary["arms"].items():
        profile = entry["profile"]
        line, = ax.plot(taus, profile["value"], lw=2, label=f"{method_name(arm)} ({entry['runs']} runs)")
        ax.fill_between(taus, profile["low"], profile["high"], color=line.get_color(), alpha=0.2)
    ax.set_xlabel("Success rate threshold tau (%)")
    ax.set_ylabel("Fraction of runs x scenes with SR > tau")
    ax.set_xlim(0, 100)
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower left")
    ax.set_title(f"Performance profiles over {', '.join(summary['tasks'])} "
                 f"({100 * summary['confidence']:.0f}% bands)", fontsize=9)
    return save_figure(fig, path)


def plot_learning_curves(sources: list[str | Path], path: Path, labels: list[str] | None = None,
                         groups: list[str] | None = None) -> Path:
    """Learning curves (``crl.learning_curves``) with the methods named as the tables name them."""
    return learning_curves.plot_learning_curves(sources, path, labels, name=method_name, groups=groups)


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
