"""The oracle's cost per flown UAV-step against rendering the same UAVs' views, and its outcomes, in one run.

Flies ``--layouts`` cube layouts of the ``study`` world (the test seed stream) with the oracle, timing its planning
(``OraclePolicy.plan``) and the env's depth rendering (``MultiUAVEnv._frames``) per flown UAV-step, and the seeker
on the same layouts for the floor. Prints both times, their ratio (target: planning <= rendering) and each policy's
outcome shares.

    python benchmarks/bench_oracle.py --layouts 20 --shape cube
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import time

from crl.config.worlds import world_config
from crl.evaluate.flying import fly_episode
from crl.evaluate.suites import episode_seeds
from crl.sim import MultiUAVEnv
from crl.sim.builtin_policies import builtin_policy


class Timed:
    """Wraps a bound method, summing the seconds spent in it."""

    def __init__(self, owner, name: str):
        self.function, self.seconds = getattr(owner, name), 0.0
        setattr(owner, name, self)

    def __call__(self, *args, **kwargs):
        started = time.perf_counter()
        try:
            return self.function(*args, **kwargs)
        finally:
            self.seconds += time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--layouts", type=int, default=20)
    parser.add_argument("--shape", default="cube")
    args = parser.parse_args()
    sim = dataclasses.replace(world_config("study"), shape=args.shape)
    seeds = episode_seeds(0, 0, args.layouts)
    with MultiUAVEnv(sim) as env:
        oracle = builtin_policy("oracle", sim)
        fly_episode(env, oracle, seeds[0][0])  # compiles the numba kernels outside the timing
        render, plan = Timed(env, "_frames"), Timed(oracle, "plan")
        outcomes = {}
        uav_steps = 0
        started = time.perf_counter()
        counts = collections.Counter()
        for reset_seed, _ in seeds:
            obs = env.reset(seed=reset_seed)
            oracle.bind(env)
            while env.active.any():
                uav_steps += int(env.active.sum())
                obs, *_ = env.step(oracle.act(obs))
            counts.update(env.outcomes)
        wall = time.perf_counter() - started
        outcomes["oracle"] = counts
        seeker = builtin_policy("seeker", sim)
        outcomes["seeker"] = collections.Counter(
            r["outcome"] for reset_seed, _ in seeds for r in fly_episode(env, seeker, reset_seed)[0])
    per_step = 1e3 / uav_steps
    print(f"oracle in the study world, {args.shape}, {args.layouts} layouts x {sim.num_uavs} UAVs: {uav_steps} flown "
          f"UAV-steps in {wall:.1f} s ({uav_steps / wall:.0f} UAV-steps/s)")
    print(f"planning {plan.seconds * per_step:.2f} ms per UAV-step, rendering {render.seconds * per_step:.2f} ms per "
          f"UAV-step: ratio {plan.seconds / render.seconds:.2f} (target <= 1)")
    for name, counts in outcomes.items():
        total = sum(counts.values())
        print(f"{name:>7}: " + ", ".join(f"{kind} {100 * n / total:.1f} %" for kind, n in counts.most_common()))


if __name__ == "__main__":
    main()
