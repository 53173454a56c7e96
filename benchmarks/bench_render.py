"""``render()`` of ``crl/SingleUAV-v0`` against its step, all measured in this run on this machine.

(a) ``env.step``: 8 UAVs, 84 x 84 (the defaults), UAV 0 on random actions;
(b) ``env.render()`` now: the agent's depth view and the map, OpenCV into one canvas, the map's
    static part drawn once per scene; (b') the fleet picture (every UAV's view, the fleet envs' render);
(c) the picture as it was drawn before (a new matplotlib figure per frame; the reference below,
    kept only here);
(d) whole episodes under ``gymnasium.wrappers.RecordVideo`` against the same episodes without it
    (same seed, UAV 0 on the scripted policy, alternated ``--episodes`` times, medians), when moviepy
    is installed. RecordVideo's cost is ffmpeg's encoding at close, in a child process.
Prints b/a (target <= 0.5), c/a and d's ratio (target <= 1.5), each as CPU time (this process and its
finished children: ffmpeg) and as wall time. On a machine that other work keeps busy, a niced run's
wall time is mostly waiting for a core, so read its CPU ratios; on an idle one wall time is what a
user waits (ffmpeg's threads then run beside the episode's end).

    python benchmarks/bench_render.py [--steps 40] [--episodes 3]
"""

from __future__ import annotations

import argparse
import os
import statistics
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


def cpu_seconds() -> float:
    """CPU time of this process and of its children that have finished (ffmpeg, once RecordVideo closes)."""
    times = os.times()
    return time.process_time() + times.children_user + times.children_system


def timed(fn) -> tuple[float, float]:
    """(CPU, wall) seconds of one call."""
    cpu, wall = cpu_seconds(), time.perf_counter()
    fn()
    return cpu_seconds() - cpu, time.perf_counter() - wall


def mean_seconds(fn, repeats: int) -> tuple[float, float]:
    fn()  # warm up
    cpu, wall = timed(lambda: [fn() for _ in range(repeats)])
    return cpu / repeats, wall / repeats


def episode_steps(env, seed: int) -> int:
    """One whole episode, reset to close (which is when RecordVideo encodes); UAV 0 flies the scripted
    policy, so the episode is a whole flight, not an early crash."""
    policy = ScriptedPolicy(env.unwrapped.config)
    obs, _ = env.reset(seed=seed)
    steps, done = 0, False
    while not done:
        action = policy.act({key: value[None] for key, value in obs.items()})[0]
        obs, _, terminated, truncated, _ = env.step(action)
        steps, done = steps + 1, terminated or truncated
    env.close()
    return steps


def ratio_line(name: str, measured: tuple[float, float], baseline: tuple[float, float], target: str = "") -> str:
    (cpu, wall), (base_cpu, base_wall) = measured, baseline
    return (f"{name:<24} cpu {cpu * 1e3:8.1f} ms  wall {wall * 1e3:8.1f} ms   "
            f"ratio cpu {cpu / base_cpu:5.2f}  wall {wall / base_wall:5.2f}{target}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=40, help="Steps (and renders) averaged over.")
    parser.add_argument("--baseline-frames", type=int, default=5, help="Matplotlib frames averaged over (slow).")
    parser.add_argument("--episodes", type=int, default=3, help="Episodes with and without RecordVideo (medians).")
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
    fleet_s = mean_seconds(lambda: inner._picture.draw(inner._obs), args.steps)
    trails = [np.array(t) for t in inner._picture.painter.trails]
    before_s = mean_seconds(lambda: matplotlib_frame(inner.env, inner._obs, trails), args.baseline_frames)
    (height, width, _), (fleet_height, fleet_width, _) = inner.render().shape, inner._picture.draw(inner._obs).shape
    print(f"picture {width} x {height} px, the fleet's {fleet_width} x {fleet_height}")
    env.close()
    print(ratio_line("(a) step", step_s, step_s))
    print(ratio_line("(b) render, OpenCV", render_s, step_s, "  b/a (target <= 0.5)"))
    print(ratio_line("(b') fleet picture", fleet_s, step_s, "  b'/a"))
    print(ratio_line("(c) render, matplotlib", before_s, step_s, "  c/a"))

    try:
        import moviepy  # noqa: F401  imported here, not inside the timed close
    except ImportError:
        print("(d) skipped: RecordVideo needs moviepy (pip install 'crl[rl]')")
        return
    plain, recorded, steps = [], [], set()
    with tempfile.TemporaryDirectory() as folder:
        for episode in range(args.episodes + 1):  # the first pair warms the page cache for ffmpeg
            plain_env = gymnasium.make("crl/SingleUAV-v0", render_mode="rgb_array")
            video_env = gymnasium.wrappers.RecordVideo(gymnasium.make("crl/SingleUAV-v0", render_mode="rgb_array"),
                                                       os.path.join(folder, str(episode)),
                                                       episode_trigger=lambda episode: True)
            plain_times = timed(lambda env=plain_env: steps.add(episode_steps(env, args.seed)))
            video_times = timed(lambda env=video_env: steps.add(episode_steps(env, args.seed)))
            if episode:
                plain.append(plain_times)
                recorded.append(video_times)
    assert len(steps) == 1, steps
    median = [tuple(statistics.median(values) for values in zip(*runs)) for runs in (plain, recorded)]
    print(ratio_line(f"(d) episode, {steps.pop()} steps", median[0], median[0]))
    print(ratio_line("(d) under RecordVideo", median[1], median[0], "  (target <= 1.5)"))


if __name__ == "__main__":
    main()
