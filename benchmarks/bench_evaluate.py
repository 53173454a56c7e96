"""Evaluation with workers: one task per (scenario, seed) against one per (scenario, seed, policy file).

The study suite has three scenarios, so two workers split into (scenario, seed) tasks leave one idle
for a third of the time; split by policy file they stay busy. Both plans fly the same trials (checked
here), so the ratio is the whole effect of the split.

    python benchmarks/bench_evaluate.py RUN [RUN ...] [--episodes 3] [--workers 2]

RUN is a finetune run folder (its best policy is flown), e.g. runs/cpu/finetune/crl-frozen-p0-f0.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from crl.config import EvaluateConfig, build
from crl.evaluate.runner import ordered_trials, parse_policies, plan_tasks, run_tasks_on


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+")
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    specs = [f"{Path(run).name}={run}:best" for run in args.runs]
    cfg = build(EvaluateConfig, "cpu", suite="generalisation", policies=specs, episodes=args.episodes, seeds=1,
                workers=args.workers, out="unused")
    entries = parse_policies(cfg.policies)
    timed = {}
    for by_policy in (False, True):
        tasks = plan_tasks(cfg, entries, by_policy=by_policy)
        start = time.perf_counter()
        results = run_tasks_on(tasks, args.workers, lambda n: None)
        timed[by_policy] = (time.perf_counter() - start, len(tasks), ordered_trials(tasks, results, entries))
    for by_policy, (seconds, count, _) in timed.items():
        print(f"{'per policy file' if by_policy else 'per (scenario, seed)'}: {count} tasks, {seconds:.1f} s")
    print(f"split / whole: {timed[True][0] / timed[False][0]:.2f}; same trials: {timed[True][2] == timed[False][2]}")


if __name__ == "__main__":
    main()
