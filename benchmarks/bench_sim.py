"""Simulator throughput for 8 UAVs at 84x84, all measured in this run on this machine.

(a) render-only limit: bare getCameraImage depth calls on the same scene (frames/s);
(b) MultiUAVEnv.step: UAV-steps/s including physics (48 substeps of 240 Hz), crash checks,
    depth conversion and observation stacking;
(c) the same getCameraImage call with RGB + segmentation + shadows, as a typical
    vision-drone simulator renders. Prints b/a (target >= 0.75) and a/c.

    python benchmarks/bench_sim.py [--seconds 10]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from crl.config import SimConfig
from crl.sim import MultiUAVEnv


def timed(fn, seconds: float) -> float:
    """Calls of ``fn`` per second (each call returns how many units it did)."""
    fn()  # warm up (numba compile, scene build)
    done, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        done += fn()
    return done / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=8.0)
    parser.add_argument("--image-size", type=int, default=84)
    args = parser.parse_args()
    cfg = SimConfig(image_size=args.image_size)
    env = MultiUAVEnv(cfg)
    env.reset(seed=0)
    scene = env._render_scene(cfg.shape)
    scene.sync(env.state.position, env.state.euler, env.active, env._pose_version)
    views = env.camera.view_matrices(env.state.position, env.state.euler)
    projection = env.camera.projection
    size = cfg.image_size

    def render_depth_only():
        for view in views:
            scene.zbuffer(view, projection)
        return len(views)

    def render_full():
        for view in views:
            _, _, rgb, depth, seg = scene.client.getCameraImage(
                size, size, viewMatrix=view, projectionMatrix=projection, renderer=scene.renderer, shadow=1)
            np.asarray(rgb), np.asarray(depth), np.asarray(seg)
        return len(views)

    state = {"obs": None, "episode": 0}
    forward = np.tile([0.0, 0.0, 0.0], (cfg.num_uavs, 1))  # 1 m/s straight on

    def env_step():
        if state["obs"] is None or not env.active.any():
            state["episode"] += 1
            state["obs"] = env.reset(seed=state["episode"])
        flying = int(env.active.sum())
        state["obs"], *_ = env.step(forward)
        return flying

    # Interleave the measurements and keep each one's best, so load from other processes
    # on this shared machine does not bias the ratio.
    render_limit = step_rate = full_rate = 0.0
    for _ in range(3):
        render_limit = max(render_limit, timed(render_depth_only, args.seconds / 3))
        step_rate = max(step_rate, timed(env_step, args.seconds / 3))
        full_rate = max(full_rate, timed(render_full, args.seconds / 3))
    env.close()
    print(f"8 UAVs, {size}x{size}, TinyRenderer, 1 core")
    print(f"(a) render-only limit, depth getCameraImage : {render_limit:8.0f} frames/s")
    print(f"(b) MultiUAVEnv.step (physics + render)     : {step_rate:8.0f} UAV-steps/s")
    print(f"(c) getCameraImage RGB + seg + shadows      : {full_rate:8.0f} frames/s")
    print(f"b/a = {step_rate / render_limit:.3f}   (target >= 0.75)")
    print(f"a/c = {render_limit / full_rate:.3f}   (depth-only speed-up over a full vision render)")


if __name__ == "__main__":
    main()
