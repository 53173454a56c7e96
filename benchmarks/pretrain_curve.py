"""Probe scores against pretraining steps (issue 30, item 4): where does pretraining stop improving what probes see?

For each ``--objective`` it pretrains one run on ``--data`` to each of ``--steps`` in turn (each a ``--resume`` of
the one before with a larger ``--max-steps``, so the points lie on one run: a resumed run equals an uninterrupted
one, docs/reliability.md), keeps that point's ``encoder.pt`` and ``probe.json`` under ``--work/<objective>/steps-N``
and prints d_min R^2 (all rows and obstacle rows), bearing R^2 and the invariance ratio per point, with the wall
seconds each segment took. The cpu study pretrains 300 steps of batch 64. With ``--controls STEPS``, the first
objective's encoder at that point is probed again fed depth averaged over each ``--pooling`` block size (the
positive control's candidates) and beside a random encoder of the same spec: what the control carries less of.

    python benchmarks/pretrain_curve.py --data W/data --work W/curve --objective rae-flown crl --steps 100 300 600 1200
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import torch

from crl.nets import Encoder, read_encoder_file, save_encoder
from crl.pretrain.probes import probe

SCORES = (("d_min_r2", "d_min R2"), ("d_min_obstacle_r2", "d_min R2 (obstacle rows)"), ("bearing_r2", "bearing R2"),
          ("invariance_ratio", "invariance"))


def point(data: Path, run: Path, objective: str, steps: int, args) -> dict:
    """Pretrain ``run`` on to ``steps`` (resuming it when it exists); that point's probe scores and seconds."""
    kept = args.work / objective / f"steps-{steps}"
    if (kept / "point.json").exists():
        return json.loads((kept / "point.json").read_text())
    command = [sys.executable, "-m", "crl", "pretrain", str(data), "--preset", "cpu", "--objective", objective,
               "--seed", str(args.seed), "--batch-size", str(args.batch_size), "--max-steps", str(steps),
               "--out", str(run), "--quiet"]
    if (run / "checkpoints" / "last.ckpt").exists():
        command += ["--resume", "last"]
    started = time.perf_counter()
    subprocess.run(command, check=True)
    seconds = time.perf_counter() - started
    kept.mkdir(parents=True, exist_ok=True)
    for name in ("encoder.pt", "probe.json"):
        shutil.copy2(run / name, kept / name)
    probe = json.loads((kept / "probe.json").read_text())
    result = {"steps": steps, "seconds": seconds, **{key: probe.get(key) for key, _ in SCORES}}
    (kept / "point.json").write_text(json.dumps(result))
    return result


def controls(data: Path, encoder_file: Path, poolings: list[int], out: Path, seed: int,
             with_random: bool = True) -> dict[str, dict]:
    """Probe scores of ``encoder_file`` fed block-averaged depth, and of a random encoder of its spec."""
    loaded = read_encoder_file(encoder_file)
    torch.manual_seed(seed)
    variants = {"random": Encoder(loaded.spec)} if with_random else {}
    for block in poolings:
        pooled = Encoder(dataclasses.replace(loaded.spec, input_pooling=block))
        pooled.load_state_dict(loaded.encoder.state_dict())
        variants[f"pooled {block}x{block}"] = pooled
    scores = {}
    for name, encoder in variants.items():
        folder = out / name.replace(" ", "-")
        path = save_encoder(folder / "encoder.pt", encoder, None, loaded.metadata)
        result = probe(path, data, out=folder / "probe", overwrite=True)
        scores[name] = {key: getattr(result, key) for key, _ in SCORES}
    return scores


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--work", type=Path, required=True)
    parser.add_argument("--objective", nargs="+", default=["rae-flown", "crl"])
    parser.add_argument("--steps", type=int, nargs="+", default=[100, 300, 600, 1200])
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--controls", type=int, help="probe the first objective's encoder at this point pooled")
    parser.add_argument("--pooling", type=int, nargs="+", default=[4, 8, 16])
    args = parser.parse_args()
    for objective in args.objective:
        run = args.work / objective / "run"
        points = [point(args.data, run, objective, steps, args) for steps in sorted(args.steps)]
        print(f"\n{objective}, batch {args.batch_size}, pretrain seed {args.seed}")
        print(f"{'steps':>6}{'segment s':>11}" + "".join(f"{label:>26}" for _, label in SCORES))
        for p in points:
            print(f"{p['steps']:>6}{p['seconds']:>11.0f}"
                  + "".join(f"{p[key]:>26.3f}" if p[key] is not None else f"{'-':>26}" for key, _ in SCORES))
    if args.controls:
        objective = args.objective[0]
        kept = args.work / objective / f"steps-{args.controls}"
        scores = controls(args.data, kept / "encoder.pt", args.pooling, kept / "controls", args.seed)
        (kept / "controls.json").write_text(json.dumps(scores, indent=1))
        print(f"\n{objective} at {args.controls} steps, fed coarser depth, and a random encoder")
        for name, row in scores.items():
            print(f"{name:<16}" + "".join(f"{row[key]:>26.3f}" for key, _ in SCORES))


if __name__ == "__main__":
    main()
