"""The protocol pilot (issue 30): how well each training protocol tells encoders apart, against its run-to-run noise.

For one protocol (``--algorithm sac`` or ``dagger``, at ``--episodes``), it trains ``--seeds`` runs on each of three
frozen encoders in the ``study`` world: the pretrained encoder (``--encoder``, e.g. SAC+RAE's ``rae-flown``), the
positive control (the same encoder fed depth averaged over ``--pooling`` pixel blocks) and a random encoder. Each
run's selected policy (``RUN:best``, chosen on validation scenes) then flies the same ``--layouts`` cube test layouts
(the ``test`` seed stream), as do the oracle, the scripted avoider and the seeker. It prints, per encoder, SR cube
per run, the mean and the run-to-run sd, minutes per run and the share of runs whose best validation is their
last; and the positive control's loss and the random encoder's difference against the intact encoder with crossed
bootstrap intervals (runs and layouts resampled: ``crl.evaluate.between_runs``). Everything lands in
``--work/<algorithm>-e<episodes>/pilot.json``; finished runs are reused on a rerun.

    python benchmarks/pilot_protocols.py --work W --encoder W/pretrain/rae-flown-p0/encoder.pt --algorithm dagger
"""

from __future__ import annotations

import argparse
import concurrent.futures
import csv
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
from crl.finetune.selection import resolve_policy_source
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
               f"--set=eval_every={args.eval_every}", "--set=eval_episodes=8", "--set=replay_capacity=50000",
               f"--set=updates_per_episode={args.updates}", "--quiet", *args.extra]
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


def best_is_last(run: Path) -> bool:
    with open(run / "evaluations.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    by_episode: dict[int, list[float]] = {}
    for row in rows:
        by_episode.setdefault(int(row["episode"]), []).append(float(row["success_rate"]))
    means = {episode: np.mean(values) for episode, values in by_episode.items()}
    best = max(means.values())
    return max(episode for episode, value in means.items() if value == best) == max(means)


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
    parser.add_argument("--pooling", type=int, default=8)
    parser.add_argument("--layouts", type=int, default=20)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--extra", nargs="*", default=[], help="more crl finetune flags, e.g. --set=lr=1e-3")
    args = parser.parse_args()
    folder = args.work / f"{args.algorithm}-e{args.episodes}"
    encoders = {"intact": (args.encoder, 1), "control": (args.encoder, args.pooling), "random": ("random", 1)}
    runs = {(name, seed): folder / f"{name}-f{seed}" for name in encoders for seed in args.seeds}
    with concurrent.futures.ThreadPoolExecutor(args.jobs) as pool:  # each run is its own crl process
        seconds = dict(zip(runs, pool.map(lambda key: train(runs[key], *encoders[key[0]], key[1], args), runs)))
    sources = {key: resolve_policy_source(f"{run}:best") for key, run in runs.items()}
    with concurrent.futures.ProcessPoolExecutor(args.jobs) as pool:
        flown = dict(zip(sources, pool.map(fly, sources.values(), [args.layouts] * len(sources))))
        anchors_file = args.work / f"anchors-{args.layouts}.json"
        if anchors_file.exists():
            anchors = json.loads(anchors_file.read_text())
        else:
            anchors = dict(zip(ANCHORS, pool.map(fly, ANCHORS, [args.layouts] * len(ANCHORS))))
            anchors_file.write_text(json.dumps(anchors))
    matrix = {name: np.array([np.mean(flown[name, s], axis=1) for s in args.seeds]) for name in encoders}
    result = {"algorithm": args.algorithm, "episodes": args.episodes, "updates_per_episode": args.updates,
              "seeds": args.seeds, "layouts": args.layouts, "pooling": args.pooling, "encoder": args.encoder,
              "extra": args.extra, "anchors": {name: float(np.mean(v)) for name, v in anchors.items()}, "encoders": {}}
    for name in encoders:
        per_run = matrix[name].mean(axis=1)
        result["encoders"][name] = {
            "sr_cube_per_run": per_run.tolist(), "sr_cube": float(per_run.mean()), "run_sd": float(per_run.std(ddof=1)),
            "minutes_per_run": float(np.mean([seconds[name, s] for s in args.seeds]) / 60),
            "best_is_last": float(np.mean([best_is_last(runs[name, s]) for s in args.seeds]))}
    result["control_loss"] = interval(matrix["intact"], matrix["control"], 1)
    result["random_difference"] = interval(matrix["intact"], matrix["random"], 2)
    (folder / "pilot.json").write_text(json.dumps(result, indent=1))
    print(f"protocol {args.algorithm}, {args.episodes} episodes x {args.updates} updates, {len(args.seeds)} runs per "
          f"encoder, {args.layouts} cube test layouts x 8 UAVs")
    print("anchors: " + ", ".join(f"{name} {100 * v:.1f} %" for name, v in result["anchors"].items()))
    print(f"{'encoder':<10}{'SR cube per run (%)':<28}{'mean':>7}{'run sd':>8}{'min/run':>9}{'best=last':>11}")
    for name, row in result["encoders"].items():
        runs_text = ", ".join(f"{100 * v:.1f}" for v in row["sr_cube_per_run"])
        print(f"{name:<10}{runs_text:<28}{100 * row['sr_cube']:>7.1f}{100 * row['run_sd']:>8.1f}"
              f"{row['minutes_per_run']:>9.1f}{row['best_is_last']:>11.2f}")
    for key, text in (("control_loss", "intact - positive control"), ("random_difference", "intact - random")):
        e = result[key]
        print(f"{text}: {100 * e['value']:+.1f} pp [{100 * e['low']:+.1f}, {100 * e['high']:+.1f}]")


if __name__ == "__main__":
    main()
