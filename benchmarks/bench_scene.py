"""What decides the trials of a scene: the floor or the obstacles. Each scene against the old band in one run.

Per scene, on the same seeded layouts:
(a) the share of frames (scripted policy, flown shape cube) in which an obstacle, not the floor,
    sets d_min: the frame's d_min with the obstacles is below the same instant rendered without them;
(b) how the scripted policy's and the obstacle-blind goal seeker's trials end (arrived, obstacle,
    floor, uav, out_of_volume, timeout shares);
(c) the obstacle-decided share f_obs = SR(no obstacles) - SR(cube) per policy (obstacles are drawn
    after starts and goals, so ``num_obstacles: 0`` keeps the layouts).

    python benchmarks/bench_scene.py [--episodes 20] [--scenes old,paper,hard]

Scenes: ``old`` is the band this project used before (heights 1-3 m, start-goal 2-12 m), ``paper``
the defaults (the authors' 3-7 m band, horizontal start-goal 8-10 m), ``hard`` the evaluation
scene option of that name (``crl.evaluate.suites.SCENES``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import numpy as np

from crl.config import SimConfig
from crl.evaluate.suites import SCENES
from crl.policy_source import make_policy
from crl.sim import MultiUAVEnv
from crl.sim.world import OUTCOMES

SCENE_OVERRIDES = {"old": {"flight_band": (1.0, 3.0), "start_goal_distance": (2.0, 12.0)}, **dict(SCENES.items())}


def fly(sim: SimConfig, policy_name: str, episodes: int, seed: int, frame_share: bool) -> dict:
    """Outcome counts of ``episodes`` seeded episodes and, if asked, the obstacle-set d_min frame count."""
    outcomes = dict.fromkeys(OUTCOMES, 0)
    frames = obstacle_frames = 0
    with MultiUAVEnv(sim) as env:
        for episode in range(episodes):
            reset_seed, policy_seed = (int(s) for s in np.random.SeedSequence([seed, episode]).generate_state(2))
            obs = env.reset(seed=reset_seed)
            policy = make_policy(policy_name, sim, policy_seed)
            while env.active.any():
                if frame_share:
                    flying = env.active.copy()
                    views = env.render_variants([sim.shape, "none"])[:, flying]  # [2, n, H, W]
                    d_min = views.reshape(2, len(views[0]), -1).min(axis=2)
                    frames += int(flying.sum())
                    obstacle_frames += int((d_min[0] < d_min[1] - 1e-3).sum())
                obs, _, _, truncated, _ = env.step(policy.act(obs))
                if truncated.any():
                    break
            for record in env.records():
                outcomes[record["outcome"]] += 1
    return {"outcomes": outcomes, "frames": frames, "obstacle_frames": obstacle_frames}


def shares(outcomes: dict) -> dict:
    total = max(sum(outcomes.values()), 1)
    return {k: v / total for k, v in outcomes.items() if v}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--uavs", type=int, default=8)
    parser.add_argument("--image-size", type=int, default=84)
    parser.add_argument("--scenes", default="old,paper,hard")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", default=None, help="also write the numbers here")
    args = parser.parse_args()
    results = {}
    for name in args.scenes.split(","):
        base = SimConfig(num_uavs=args.uavs, image_size=args.image_size, seed=args.seed)
        sim = dataclasses.replace(base, **SCENE_OVERRIDES[name])
        empty = dataclasses.replace(sim, num_obstacles=0)
        start = time.perf_counter()
        row = {"sim": SCENE_OVERRIDES[name]}
        for policy in ("scripted", "seeker"):
            flown = fly(sim, policy, args.episodes, args.seed, frame_share=policy == "scripted")
            clear = fly(empty, policy, args.episodes, args.seed, frame_share=False)
            trials = sum(flown["outcomes"].values())
            row[policy] = {
                "trials": trials, "shares": shares(flown["outcomes"]),
                "success_no_obstacles": clear["outcomes"]["arrived"] / trials,
                "obstacle_decided": (clear["outcomes"]["arrived"] - flown["outcomes"]["arrived"]) / trials,
            }
            if policy == "scripted":
                row["obstacle_sets_d_min"] = flown["obstacle_frames"] / max(flown["frames"], 1)
                row["frames"] = flown["frames"]
        row["seconds"] = time.perf_counter() - start
        results[name] = row
        scripted, seeker = row["scripted"], row["seeker"]
        print(f"{name}: obstacle sets d_min in {row['obstacle_sets_d_min']:.1%} of {row['frames']} frames; "
              f"scripted floor crashes {scripted['shares'].get('floor', 0):.1%}, obstacle crashes "
              f"{scripted['shares'].get('obstacle', 0):.1%}, f_obs {scripted['obstacle_decided']:+.1%}; "
              f"seeker obstacle crashes {seeker['shares'].get('obstacle', 0):.1%}, floor "
              f"{seeker['shares'].get('floor', 0):.1%}, f_obs {seeker['obstacle_decided']:+.1%} "
              f"({scripted['trials']} trials each, {row['seconds']:.0f} s)", flush=True)
        print(f"  scripted {scripted['shares']}\n  seeker   {seeker['shares']}", flush=True)
    if "old" in results:
        for name, row in results.items():
            if name != "old":
                print(f"{name}/old: obstacle-set d_min frames "
                      f"x{row['obstacle_sets_d_min'] / max(results['old']['obstacle_sets_d_min'], 1e-9):.2f}")
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(results, handle, indent=2)


if __name__ == "__main__":
    main()
