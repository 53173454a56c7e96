"""``render()`` of ``crl/SingleUAV-v0`` against its step, all measured in this run on this machine.

(a) ``env.step``: 8 UAVs, 84 x 84 (the defaults), UAV 0 on random actions;
(b) ``env.render()`` now: OpenCV into one canvas, the map's static part drawn once per scene;
(c) the picture as it was drawn before (a new matplotlib figure per frame; the reference below,
    kept only here);
(d) one episode under ``gymnasium.wrappers.RecordVideo`` against the same episode without it
    (same seed, UAV 0 on the scripted policy), when moviepy is installed.
Prints b/a (target <= 0.5), c/a and d's ratio (target <= 1.5).

    python benchmarks/bench_render.py [--steps 40]
"""

from __future__ import annotations

import argparse
import tempfile
import time

import gymnasium
import numpy as np

import crl.sim  # noqa: F401  registers the ids
from crl.sim.builtin_policies import ScriptedPolicy


def matplotlib_frame(env, obs, trails) -> np.ndarray:
    """The render before OpenCV (crl.sim.preview.draw_frame + figure_to_rgb at aaf2413), the baseline."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n, cfg, scene = env.num_uavs, env.config, env.scene
    cols = min(n, 4)
    rows = int(np.ceil(n / cols))
    fig = plt.figure(figsize=(3 * cols + 5, 3 * rows), dpi=80)
    grid = fig.add_gridspec(rows, cols + 2)
    for i in range(n):
        ax = fig.add_subplot(grid[i // cols, i % cols])
        ax.imshow(obs["depth"][i, -1], cmap="viridis_r", vmin=cfg.depth_min, vmax=cfg.depth_max)
        ax.set_title(f"UAV {i} ({env.outcomes[i]})", fontsize=8)
        ax.axis("off")
    ax = fig.add_subplot(grid[:, cols:])
    colours = plt.cm.tab10(np.arange(n) % 10)
    for shape, centre, _ in scene.obstacles(cfg):
        ax.add_patch(plt.Circle(centre[:2], shape.size / 2, color="grey", alpha=0.7))
        ax.annotate(shape.name, centre[:2], fontsize=7, ha="center", va="center")
    for i in range(n):
        ax.plot(*scene.starts[i, :2], "o", color=colours[i])
        ax.plot(*scene.goals[i, :2], "*", color=colours[i], markersize=12)
        ax.plot(trails[i][:, 0], trails[i][:, 1], "-", color=colours[i], lw=1)
        ax.plot(*env.state.position[i, :2], "^", color=colours[i])
    ax.set_xlim(-cfg.arena[0] / 2 - 1, cfg.arena[0] / 2 + 1)
    ax.set_ylim(-cfg.arena[1] / 2 - 1, cfg.arena[1] / 2 + 1)
    ax.set_aspect("equal")
    ax.set_title(f"top-down: {cfg.shape}, {cfg.weather}, step {env.step_count}", fontsize=9)
    fig.tight_layout()
    fig.canvas.draw()
    image = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return image


def mean_seconds(fn, repeats: int) -> float:
    fn()  # warm up
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - start) / repeats


def episode_seconds(env, seed: int) -> tuple[float, float, int]:
    """Wall time of one whole episode (reset to close, which is when RecordVideo encodes), of its close
    alone, and its steps; UAV 0 flies the scripted policy, so the episode is a whole flight, not an early crash."""
    policy = ScriptedPolicy(env.unwrapped.config)
    start = time.perf_counter()
    obs, _ = env.reset(seed=seed)
    steps, done = 0, False
    while not done:
        action = policy.act({key: value[None] for key, value in obs.items()})[0]
        obs, _, terminated, truncated, _ = env.step(action)
        steps, done = steps + 1, terminated or truncated
    closing = time.perf_counter()
    env.close()
    end = time.perf_counter()
    return end - start, end - closing, steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=40, help="Steps (and renders) averaged over.")
    parser.add_argument("--baseline-frames", type=int, default=5, help="Matplotlib frames averaged over (slow).")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    env = gymnasium.make("crl/SingleUAV-v0", render_mode="rgb_array")
    env.reset(seed=args.seed)
    env.action_space.seed(args.seed)
    inner = env.unwrapped

    def step():
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            env.reset()

    step_s = mean_seconds(step, args.steps)
    render_s = mean_seconds(inner.render, args.steps)
    trails = [np.array(t) for t in inner._picture.painter.trails]
    before_s = mean_seconds(lambda: matplotlib_frame(inner.env, inner._obs, trails), args.baseline_frames)
    env.close()
    print(f"(a) step                 {step_s * 1e3:8.1f} ms")
    print(f"(b) render, OpenCV       {render_s * 1e3:8.1f} ms   b/a = {render_s / step_s:.2f} (target <= 0.5)")
    print(f"(c) render, matplotlib   {before_s * 1e3:8.1f} ms   c/a = {before_s / step_s:.2f}   c/b = "
          f"{before_s / render_s:.0f}x")

    try:
        import moviepy  # noqa: F401  imported here, not inside the timed close
    except ImportError:
        print("(d) skipped: RecordVideo needs moviepy (pip install 'crl[rl]')")
        return
    plain_s, _, steps = episode_seconds(gymnasium.make("crl/SingleUAV-v0", render_mode="rgb_array"), args.seed)
    with tempfile.TemporaryDirectory() as folder:
        recorded = gymnasium.wrappers.RecordVideo(gymnasium.make("crl/SingleUAV-v0", render_mode="rgb_array"),
                                                  folder, episode_trigger=lambda episode: True)
        recorded_s, encode_s, recorded_steps = episode_seconds(recorded, args.seed)
    assert steps == recorded_steps, (steps, recorded_steps)
    print(f"(d) episode of {steps} steps: {plain_s:.2f} s plain, {recorded_s:.2f} s under RecordVideo "
          f"({encode_s:.2f} s of it moviepy's encoding at close)   ratio = {recorded_s / plain_s:.2f} (target <= 1.5)")


if __name__ == "__main__":
    main()
