"""Does a world discriminate? What the obstacles decide, and whether every shape blocks like the cube.

Two measurements, both on the same seeded layouts for every policy and shape:
(a) per candidate world (``--worlds``: registered names or ``SIZExCOUNT``, e.g. ``1.5x8``): the scripted avoider's
    and the obstacle-blind goal seeker's SR cube, SR without obstacles, f_obs = SR(no obstacles) - SR(cube) and how
    their cube trials end. Trained policies are measured by ``crl reproduce`` (docs/world.md has both);
(b) in each world of ``--shapes-worlds``, per shape and sizing rule (``--sizings``: ``paths``, ``matched``,
    ``equal``): the seeker's and the scripted avoider's obstacle-crash rate, and its difference to the cube's (the
    matching target: within +/- 3 pp).

    python benchmarks/bench_world.py [--episodes 63] [--worlds paper,study] [--shapes-worlds study,paper]
        [--sizings paths,matched,equal] [--json out.json]

The camera's image size does not change what blocks a path; 32 px (``--image-size``) keeps the run short.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

from bench_scene import fly, shares

from crl.config import SimConfig
from crl.config.worlds import WORLDS, world_config
from crl.sim.shapes import SHAPES

POLICIES = ("seeker", "scripted")


def candidate(spec: str, base: SimConfig) -> SimConfig:
    """A registered world, or ``SIZExCOUNT`` in the study world's sizing."""
    if spec in WORLDS:
        return world_config(spec, base)
    size, count = spec.split("x")
    return dataclasses.replace(world_config("study", base), obstacle_size=float(size), num_obstacles=int(count))


def world_row(sim: SimConfig, episodes: int, seed: int) -> dict:
    row = {}
    for policy in POLICIES:
        cube = fly(sim, policy, episodes, seed, frame_share=False)["outcomes"]
        clear = fly(dataclasses.replace(sim, num_obstacles=0), policy, episodes, seed, frame_share=False)["outcomes"]
        trials = sum(cube.values())
        row[policy] = {"trials": trials, "sr_cube": cube["arrived"] / trials, "sr_none": clear["arrived"] / trials,
                       "f_obs": (clear["arrived"] - cube["arrived"]) / trials, "cube_outcomes": shares(cube)}
    return row


def shape_rows(sim: SimConfig, episodes: int, seed: int, sizings: list[str]) -> dict:
    rows = {}
    for sizing in sizings:
        for name in SHAPES.names():
            flown = dataclasses.replace(sim, shape=name, shape_sizing=sizing)
            rows[f"{sizing}/{name}"] = {policy: shares(fly(flown, policy, episodes, seed,
                                                           frame_share=False)["outcomes"])
                                       .get("obstacle", 0.0) for policy in POLICIES}
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=63, help="episodes per cell (x 8 UAVs: 63 gives 504 trials)")
    parser.add_argument("--uavs", type=int, default=8)
    parser.add_argument("--image-size", type=int, default=32)
    parser.add_argument("--worlds", default="paper,study", help="registered worlds or SIZExCOUNT, comma-separated")
    parser.add_argument("--shapes-worlds", default="study,paper", help="worlds of the shape table ('' skips it)")
    parser.add_argument("--sizings", default="paths,matched,equal", help="sizing rules of the shape table")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", default=None, help="also write the numbers here")
    args = parser.parse_args()
    base = SimConfig(num_uavs=args.uavs, image_size=args.image_size, seed=args.seed)
    results: dict = {"episodes": args.episodes, "uavs": args.uavs, "image_size": args.image_size, "worlds": {},
                     "shapes": {}}
    for spec in filter(None, args.worlds.split(",")):
        start = time.perf_counter()
        row = results["worlds"][spec] = world_row(candidate(spec, base), args.episodes, args.seed)
        for policy in POLICIES:
            r = row[policy]
            print(f"{spec:>10} {policy:>8}: SR cube {r['sr_cube']:6.1%}  SR none {r['sr_none']:6.1%}  "
                  f"f_obs {r['f_obs']:+6.1%}  cube ends {r['cube_outcomes']} ({r['trials']} trials)", flush=True)
        print(f"{spec:>10}: {time.perf_counter() - start:.0f} s", flush=True)
    for world in filter(None, args.shapes_worlds.split(",")):
        sizings = args.sizings.split(",")
        rows = results["shapes"][world] = shape_rows(candidate(world, base), args.episodes, args.seed, sizings)
        trials = args.episodes * args.uavs
        print(f"obstacle-crash rate per shape in {world} ({trials} trials each; difference to the cube, "
              "pp; the matching target is +/- 3 pp for the seeker)")
        for sizing in sizings:
            cube = rows[f"{sizing}/cube"]
            for name in SHAPES.names():
                cells = "  ".join(f"{policy} {rows[f'{sizing}/{name}'][policy]:6.1%} "
                                  f"({100 * (rows[f'{sizing}/{name}'][policy] - cube[policy]):+5.1f})"
                                  for policy in POLICIES)
                print(f"  {sizing:>7} {name:>12}: {cells}", flush=True)
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(results, handle, indent=2)


if __name__ == "__main__":
    main()
