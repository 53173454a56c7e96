"""Online SAC cost per encoder mode at 84 x 84, each against its baseline in the same run.

(a) rollout UAV-steps/s: the shared policy flying every UAV (encode, act, store in the replay;
    online-crl also renders its intervention views) against the bare simulator flying random
    actions over the same scenes and steps: prints rollout / bare;
(b) SAC updates/s of batch ``--batch-size`` on a replay filled by (a), against the ``frozen`` mode
    (updates on stored latents): prints mode / frozen. On a machine with CUDA the updates are
    measured there too, with the CPU/GPU ratio;
(c) the table 7 methods' updates/s (autoaugment, drac, se) against plain SAC+RAE (``rae``) on one
    shared replay: prints method / rae, the cost of each technique.

    python benchmarks/bench_finetune.py [--preset cpu] [--hidden-dim N] [--steps 40] [--updates 30]
                                        [--modes frozen,slow,...] [--methods rae,autoaugment,drac,se]

The load average is printed: on a shared 2-core machine the numbers are only as good as the
cores are free. ``--threads`` sets torch's CPU threads (default: the preset's ``torch_threads``, as
``crl finetune`` does).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from crl.config import ENCODER_MODES, FinetuneConfig, build
from crl.finetune.train import Finetuner
from crl.nets import Encoder, EncoderSpec, save_encoder
from crl.seeds import training_episode as episode_seed
from crl.sim import MultiUAVEnv


def bare_uav_steps_per_second(cfg: FinetuneConfig, episodes: int) -> float:
    env = MultiUAVEnv(cfg.sim)
    rng = np.random.default_rng(0)
    env.reset(seed=episode_seed(cfg.seed, episodes))  # untimed: builds the scene
    steps, seconds = 0, 0.0
    for k in range(episodes):
        env.reset(seed=episode_seed(cfg.seed, k))
        start = time.perf_counter()
        while env.active.any():
            flying = int(env.active.sum())
            env.step(rng.uniform(-1, 1, (env.num_uavs, 3)))
            steps += flying
        seconds += time.perf_counter() - start
    env.close()
    return steps / seconds


def measure_mode(cfg: FinetuneConfig, episodes: int, updates: int, device: str | None) -> dict[str, float]:
    runner = Finetuner(cfg)
    try:
        runner.rollout.run(episode_seed(cfg.seed, episodes))  # untimed: builds the scenes, warms torch up
        steps, seconds = 0, 0.0
        for k in range(episodes):
            start = time.perf_counter()
            stats = runner.rollout.run(episode_seed(cfg.seed, k))
            seconds += time.perf_counter() - start
            steps += stats.uav_steps
        result = {"uav_steps_per_s": steps / seconds, "replay": len(runner.buffer)}
        result["updates_per_s"] = _updates_per_second(runner, cfg, updates)
        if device is not None:
            result["gpu_updates_per_s"] = updates_on_shared_replay(dataclasses.replace(cfg, device=device), runner,
                                                                   updates)
        return result
    finally:
        runner.close()


def updates_on_shared_replay(cfg: FinetuneConfig, filled: Finetuner, updates: int) -> float:
    """Updates/s of ``cfg``'s agent sampling the replay that ``filled`` collected."""
    runner = Finetuner(cfg)
    try:
        runner.buffer.arrays = filled.buffer.arrays
        runner.buffer.size, runner.buffer.position = filled.buffer.size, filled.buffer.position
        return _updates_per_second(runner, cfg, updates)
    finally:
        runner.close()


def _updates_per_second(runner: Finetuner, cfg: FinetuneConfig, updates: int) -> float:
    def one(step: int) -> None:
        runner.agent.update(runner.buffer.sample(cfg.batch_size, runner.device), step)

    for step in range(3):  # first-call costs (allocator, kernels) are not the steady state
        one(step)
    if runner.device.type == "cuda":
        torch.cuda.synchronize()
    start = time.perf_counter()
    for step in range(3, 3 + updates):
        one(step)
    if runner.device.type == "cuda":
        torch.cuda.synchronize()
    return updates / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="cpu")
    parser.add_argument("--modes", default=",".join(ENCODER_MODES), help="empty: skip (a) and (b)")
    parser.add_argument("--methods", default="rae,autoaugment,drac,se", help="empty: skip (c); rae is the baseline")
    parser.add_argument("--hidden-dim", type=int, default=None, help="default: the preset's")
    parser.add_argument("--batch-size", type=int, default=128)
    parser.add_argument("--uavs", type=int, default=8)
    parser.add_argument("--steps", type=int, default=40, help="episode length cap for the rollouts")
    parser.add_argument("--episodes", type=int, default=2)
    parser.add_argument("--updates", type=int, default=30)
    parser.add_argument("--threads", type=int, default=None)
    args = parser.parse_args()
    device = "cuda" if torch.cuda.is_available() else None

    with tempfile.TemporaryDirectory() as folder:
        encoder_path = save_encoder(Path(folder) / "encoder.pt", Encoder(EncoderSpec(image_size=84)))
        base = build(FinetuneConfig, args.preset, encoder_mode="scratch", out=str(Path(folder) / "run"),
                     batch_size=args.batch_size, **{"sim.image_size": 84, "sim.max_steps": args.steps,
                                                    "sim.num_uavs": args.uavs})
        if args.hidden_dim:
            base = dataclasses.replace(base, hidden_dim=args.hidden_dim)
        threads = base.torch_threads if args.threads is None else args.threads
        if threads:
            torch.set_num_threads(threads)
        print(f"preset {args.preset}: {args.uavs} UAVs, 84x84, stack {base.sim.stack}, hidden {base.hidden_dim}, "
              f"batch {base.batch_size}, episodes of <= {args.steps} steps; torch threads {torch.get_num_threads()}, "
              f"load average {os.getloadavg()[0]:.2f}" + (f"; GPU {torch.cuda.get_device_name()}" if device else ""))
        bare = bare_uav_steps_per_second(base, args.episodes)
        print(f"bare simulator, random actions: {bare:8.1f} UAV-steps/s")
        results = {}
        for mode in filter(None, args.modes.split(",")):
            cfg = dataclasses.replace(base, encoder_mode=mode,
                                      encoder=None if mode == "scratch" else str(encoder_path))
            results[mode] = r = measure_mode(cfg, args.episodes, args.updates, device)
            line = (f"{mode:>10}: rollout {r['uav_steps_per_s']:8.1f} UAV-steps/s "
                    f"({r['uav_steps_per_s'] / bare:4.2f} x bare)"
                    f"  updates {r['updates_per_s']:7.2f}/s")
            if "frozen" in results:
                line += f" ({r['updates_per_s'] / results['frozen']['updates_per_s']:5.3f} x frozen)"
            if "gpu_updates_per_s" in r:
                line += (f"  GPU {r['gpu_updates_per_s']:7.2f}/s "
                         f"({r['gpu_updates_per_s'] / r['updates_per_s']:5.1f} x CPU)")
            print(line, flush=True)
        methods = [m for m in args.methods.split(",") if m]
        if methods:
            plain = dataclasses.replace(base, method="rae", encoder_mode="scratch", encoder=None)
            filled = Finetuner(plain)
            filled.rollout.run(episode_seed(plain.seed, 0))
            rates = {}
            for method in dict.fromkeys(["rae"] + methods):
                rates[method] = updates_on_shared_replay(dataclasses.replace(plain, method=method), filled,
                                                         args.updates)
                print(f"{method:>11}: updates {rates[method]:7.2f}/s ({rates[method] / rates['rae']:5.3f} x rae)",
                      flush=True)
            filled.close()
        print(f"load average at the end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
