"""Pictures of the simulator: every UAV's depth view beside a top-down map, and episode videos."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from crl.config import SimConfig
from crl.errors import UserError
from crl.sim.env import MultiUAVEnv
from crl.sim.builtin_policies import ScriptedPolicy


def draw_frame(env: MultiUAVEnv, obs: dict[str, np.ndarray], trails: list[np.ndarray] | None = None):
    """A matplotlib figure: the newest depth frame of each UAV and a top-down map of the scene."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = env.num_uavs
    cols = min(n, 4)
    rows = int(np.ceil(n / cols))
    fig = plt.figure(figsize=(3 * cols + 5, 3 * rows), dpi=80)
    grid = fig.add_gridspec(rows, cols + 2)
    cfg = env.config
    for i in range(n):
        ax = fig.add_subplot(grid[i // cols, i % cols])
        ax.imshow(obs["depth"][i, -1], cmap="viridis_r", vmin=cfg.depth_min, vmax=cfg.depth_max)
        ax.set_title(f"UAV {i} ({env.outcomes[i]})", fontsize=8)
        ax.axis("off")
    ax = fig.add_subplot(grid[:, cols:])
    scene = env.scene
    colours = plt.cm.tab10(np.arange(n) % 10)
    for shape, centre, _ in scene.obstacles(cfg.obstacle_size):
        ax.add_patch(plt.Circle(centre[:2], cfg.obstacle_size / 2, color="grey", alpha=0.7))
        ax.annotate(shape.name, centre[:2], fontsize=7, ha="center", va="center")
    for i in range(n):
        ax.plot(*scene.starts[i, :2], "o", color=colours[i])
        ax.plot(*scene.goals[i, :2], "*", color=colours[i], markersize=12)
        if trails is not None:
            ax.plot(trails[i][:, 0], trails[i][:, 1], "-", color=colours[i], lw=1)
        ax.plot(*env.state.position[i, :2], "^", color=colours[i])
    half_x, half_y = cfg.arena[0] / 2, cfg.arena[1] / 2
    ax.set_xlim(-half_x - 1, half_x + 1)
    ax.set_ylim(-half_y - 1, half_y + 1)
    ax.set_aspect("equal")
    ax.set_title(f"top-down: {cfg.shape}, {cfg.weather}, step {env.step_count}", fontsize=9)
    fig.tight_layout()
    return fig


def figure_to_rgb(fig) -> np.ndarray:
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()


def preview(config: SimConfig, out: Path, video: Path | None = None) -> list[Path]:
    """Write ``out`` (PNG of the first instant) and optionally ``video`` (MP4 of a scripted episode)."""
    import matplotlib.pyplot as plt

    written = []
    with MultiUAVEnv(config) as env:
        obs = env.reset(seed=config.seed)
        out = Path(out)
        if out.suffix.lower() not in (".png", ".pdf", ".svg", ".jpg"):
            out = out.with_name(out.name + ".png")  # what matplotlib would write; report the real name
        out.parent.mkdir(parents=True, exist_ok=True)
        fig = draw_frame(env, obs)
        fig.savefig(out)
        plt.close(fig)
        written.append(out)
        if video is not None:
            written.append(record_video(env, ScriptedPolicy(config), Path(video), seed=config.seed))
    return written


def record_video(env: MultiUAVEnv, policy, path: Path, seed: int, fps: int = 5) -> Path:
    """An MP4 of one episode: depth views and the top-down map at each 0.2 s step."""
    import cv2
    import matplotlib.pyplot as plt
    from rich.progress import track

    obs = env.reset(seed=seed)
    path.parent.mkdir(parents=True, exist_ok=True)
    trails = [[p.copy()] for p in env.state.position]
    writer = None
    try:
        for _ in track(range(env.config.max_steps + 1), description="video", transient=True):
            fig = draw_frame(env, obs, [np.array(t) for t in trails])
            image = figure_to_rgb(fig)
            plt.close(fig)
            if writer is None:
                writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, image.shape[1::-1])
                if not writer.isOpened():
                    raise UserError(f"can't write video {str(path)!r}; check the folder and the .mp4 suffix")
            writer.write(cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
            if not env.active.any():
                break
            obs, *_ = env.step(policy.act(obs))
            for i, position in enumerate(env.state.position):
                trails[i].append(position.copy())
    finally:
        if writer is not None:
            writer.release()
    return path
