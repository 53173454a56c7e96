"""The protocol pilot (issue 30): how well each training protocol tells encoders apart, against its run-to-run noise.

For one protocol (``--algorithm sac`` or ``dagger``, at ``--episodes``), it trains ``--seeds`` runs on each of three
frozen encoders in the ``study`` world: the pretrained encoder (``--encoder``, e.g. SAC+RAE's ``rae-flown``), the
positive control (the same encoder fed depth averaged over ``--pooling`` pixel blocks) and a random encoder. Each
run's selected policy (``RUN:best``, chosen on validation scenes) then flies the same ``--layouts`` cube test layouts
(the ``test`` seed stream), as do the oracle, the scripted avoider and the seeker. It prints, per encoder, SR cube
per run, the mean and the run-to-run sd, minutes per run and the share of runs whose best validation is their
last; and the positive control's loss and the random encoder's difference against the intact encoder with crossed
bootstrap intervals (runs and layouts resampled: ``crl.evaluate.between_runs``); with ``--budgets``, the same for
the policy each run would have selected had it stopped after fewer episodes (the budget curve). Everything lands in
``--work/<algorithm>-e<episodes>/pilot-pool<pooling>.json``; finished runs are reused on a rerun.

    python benchmarks/pilot_protocols.py --work W --encoder W/pretrain/rae-flown-p0/encoder.pt --algorithm dagger
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from crl.config.worlds import WORLDS, world_config
from crl.evaluate.between_runs import endpoint, flat_arm
from crl.evaluate.flying import fly_episode
from crl.evaluate.suites import episode_seeds
from crl.finetune.selection import read_scores, select, validation_policy_path
from crl.policy_source import make_policy
from crl.sim import MultiUAVEnv

ANCHORS = ("oracle", "scripted", "seeker")


def world_flags() -> list[str]:
    return [f"--set=sim.{key}={value}" for key, value in WORLDS.get("study").items()]


def train(run: Path, encoder: str, pooling: int, seed: int, args) -> float:
    """One finetune run (skipped when it finished before); its wall seconds."""
    done = run / "pilot-done.json"
    if done.exists():
        return json.loads(done.read_text())["seconds"]
    command = [sys.executable, "-m", "crl", "finetune", "--preset", "cpu", *world_flags(), "--encoder", encoder,
               "--encoder-mode", "frozen", "--seed", str(seed), "--episodes", str(args.episodes), "--out", str(run),
               f"--set=algorithm={args.algorithm}", f"--set=input_pooling={pooling}",
               f"--set=eval_every={args.eval_every}", "--set=eval_episodes=8",
               f"--set=updates_per_episode={args.updates}", "--quiet", *args.extra]
    if args.algorithm == "dagger":  # the aggregate keeps every labelled state (30 episodes x 8 UAVs x <= 200 steps)
        command.append("--set=replay_capacity=50000")
    if (run / "checkpoints" / "last.pt").exists():
        command.append("--resume")
    started = time.perf_counter()
    subprocess.run(command, check=True)
    seconds = time.perf_counter() - started
    done.write_text(json.dumps({"seconds": seconds, "command": command}))
    return seconds


def fly(source: str, layouts: int) -> list[list[bool]]:
    """Per cube test layout, each UAV's success for ``source`` (a built-in policy or a policy file)."""
    sim = world_config("study")
    out = []
    with MultiUAVEnv(sim) as env:
        policy = make_policy(source, sim, 0)
        for reset_seed, policy_seed in episode_seeds(0, 0, layouts):
            if source in ANCHORS:
                policy = make_policy(source, sim, policy_seed)
            records, _ = fly_episode(env, policy, reset_seed)
            out.append([r["outcome"] == "arrived" for r in records])
    return out


def fly_kept(source: str, layouts: int) -> list[list[bool]]:
    """``fly`` of a run's kept policy, remembered beside it (budgets often select the same validation)."""
    cache = Path(f"{source}.pilot-{layouts}.json")
    if not cache.exists():
        cache.write_text(json.dumps(fly(source, layouts)))
    return json.loads(cache.read_text())


def selected(run: Path, budget: int) -> tuple[str, bool]:
    """The policy ``best`` selects among the validations after at most ``budget`` episodes; whether it is the last."""
    scores = [s for s in read_scores(run) if s.episode <= budget]
    best = select(scores, "best")
    return str(validation_policy_path(run, best.episode)), best.episode == max(s.episode for s in scores)


def interval(a: np.ndarray, b: np.ndarray, seed: int) -> dict:
    """Mean of a - b ([runs, layouts] each, runs paired by finetune seed) with its crossed 95 % interval."""
    first, second = flat_arm(a, "a"), flat_arm(b, "b")
    e = endpoint([(1.0, first, first.rates["values"]), (-1.0, second, second.rates["values"])], resamples=2000,
                 seed=seed)
    return {"value": e.value, "low": e.low, "high": e.high}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, required=True)
    parser.add_argument("--encoder", required=True, help="the pretrained encoder.pt (the intact arm)")
    parser.add_argument("--algorithm", default="dagger", choices=("dagger", "sac"))
    parser.add_argument("--episodes", type=int, default=30)
    parser.add_argument("--updates", type=int, default=400, help="updates per episode")
    parser.add_argument("--eval-every", type=int, default=10)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--pooling", type=int, default=84,
                        help="the control's block size (84: each frame's mean depth)")
    parser.add_argument("--encoders", nargs="+", default=["intact", "control", "random"],
                        choices=("intact", "control", "random"), help="intact and at least one other")
    parser.add_argument("--layouts", type=int, default=20)
    parser.add_argument("--budgets", type=int, nargs="*", default=[],
                        help="also select among the validations of the first N episodes (the budget curve)")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--extra", nargs="*", default=[], help="more crl finetune flags, e.g. --set=lr=1e-3")
    args = parser.parse_args()
    folder = args.work / f"{args.algorithm}-e{args.episodes}"
    encoders = {name: source for name, source in {"intact": (args.encoder, 1), "control": (args.encoder, args.pooling),
                                                  "random": ("random", 1)}.items() if name in args.encoders}
    runs = {(name, seed): folder / f"{name}{args.pooling if name == 'control' else ''}-f{seed}"
            for name in encoders for seed in args.seeds}
    with concurrent.futures.ThreadPoolExecutor(args.jobs) as pool:  # each run is its own crl process
        seconds = dict(zip(runs, pool.map(lambda key: train(runs[key], *encoders[key[0]], key[1], args), runs)))
    budgets = sorted({b for b in args.budgets if 0 < b < args.episodes} | {args.episodes})
    choice = {(key, b): selected(run, b) for key, run in runs.items() for b in budgets}
    sources = sorted({path for path, _ in choice.values()})
    with concurrent.futures.ProcessPoolExecutor(args.jobs) as pool:
        flown = dict(zip(sources, pool.map(fly_kept, sources, [args.layouts] * len(sources))))
        anchors_file = args.work / f"anchors-{args.layouts}.json"
        if not anchors_file.exists():
            anchors_file.write_text(json.dumps(dict(zip(ANCHORS, pool.map(fly, ANCHORS, [args.layouts] * 3)))))
        anchors = json.loads(anchors_file.read_text())
    result = {"algorithm": args.algorithm, "episodes": args.episodes, "updates_per_episode": args.updates,
              "seeds": args.seeds, "layouts": args.layouts, "pooling": args.pooling, "encoder": args.encoder,
              "extra": args.extra, "anchors": {name: float(np.mean(v)) for name, v in anchors.items()},
              "minutes_per_run": {name: float(np.mean([seconds[name, s] for s in args.seeds]) / 60)
                                  for name in encoders},
              "budgets": {}}
    print(f"protocol {args.algorithm}, {args.episodes} episodes x {args.updates} updates, {len(args.seeds)} runs per "
          f"encoder, {args.layouts} cube test layouts x 8 UAVs; minutes per run: "
          + ", ".join(f"{name} {m:.1f}" for name, m in result["minutes_per_run"].items()))
    print("anchors: " + ", ".join(f"{name} {100 * v:.1f} %" for name, v in result["anchors"].items()))
    for budget in budgets:
        matrix = {name: np.array([np.mean(flown[choice[(name, s), budget][0]], axis=1) for s in args.seeds])
                  for name in encoders}
        row = {"encoders": {}}
        for name in encoders:
            per_run = matrix[name].mean(axis=1)
            row["encoders"][name] = {
                "sr_cube_per_run": per_run.tolist(), "sr_cube": float(per_run.mean()),
                "run_sd": float(per_run.std(ddof=1)),
                "best_is_last": float(np.mean([choice[(name, s), budget][1] for s in args.seeds]))}
        for key, other, seed in (("control_loss", "control", 1), ("random_difference", "random", 2)):
            if other in matrix:
                row[key] = interval(matrix["intact"], matrix[other], seed)
        result["budgets"][str(budget)] = row
        print(f"\nselected among the validations of the first {budget} episodes")
        print(f"{'encoder':<10}{'SR cube per run (%)':<28}{'mean':>7}{'run sd':>8}{'best=last':>11}")
        for name, e in row["encoders"].items():
            runs_text = ", ".join(f"{100 * v:.1f}" for v in e["sr_cube_per_run"])
            print(f"{name:<10}{runs_text:<28}{100 * e['sr_cube']:>7.1f}{100 * e['run_sd']:>8.1f}"
                  f"{e['best_is_last']:>11.2f}")
        for key, text in (("control_loss", "intact - positive control"), ("random_difference", "intact - random")):
            if key not in row:
                continue
            e = row[key]
            print(f"{text}: {100 * e['value']:+.1f} pp [{100 * e['low']:+.1f}, {100 * e['high']:+.1f}]")
    (folder / f"pilot-pool{args.pooling}.json").write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
