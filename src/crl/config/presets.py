"""Presets: the same scale for every command, as small dicts of overrides per config section."""

from __future__ import annotations

from typing import Any

# Presets: the same scale for every command. ``paper`` is the defaults.
PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    "smoke": {
        "sim": {"num_uavs": 2, "num_obstacles": 2, "image_size": 32, "max_steps": 12},
        "collect": {"episodes": 2, "episodes_per_shard": 1},
        "pretrain": {"max_epochs": 1, "max_steps": 4, "batch_size": 8, "num_workers": 0},
        "finetune": {"episodes": 2, "updates_per_episode": 2, "batch_size": 8, "warmup_episodes": 1,
                     "hidden_dim": 32, "checkpoint_every": 1, "replay_capacity": 1000, "eval_episodes": 1},
        "evaluate": {"episodes": 2, "seeds": 1, "uav_counts": [2, 4], "obstacle_counts": [1, 2],
                     "bootstrap_resamples": 200},
        "reproduce": {"preset": "smoke", "pretrain_seeds": [0], "finetune_seeds": [0], "encoder_mode": "frozen",
                      "eval_episodes": 1, "eval_seeds": 1},
    },
    "cpu": {
        "sim": {"image_size": 84},
        "collect": {"episodes": 60, "episodes_per_shard": 10},
        "pretrain": {"max_epochs": 8, "batch_size": 128},
        # lr 3e-4, not table 4's 1e-3: frozen-CRL runs diverged at 1e-3 (docs/finetune.md, "Learning rate").
        "finetune": {"episodes": 150, "hidden_dim": 256, "lr": 3e-4, "eval_every": 50, "eval_episodes": 6},
        "evaluate": {"episodes": 20, "seeds": 2},
        # The study (docs/cpu_study, STUDY.md), in the `study` world (docs/world.md), on the protocol the pilot chose
        # (docs/protocols.md): the policy head imitates the oracle (DAgger) on frozen encoders, because SAC at this
        # budget stops mid-climb and its runs spread by 14.6 pp against imitation's 5.8. 2 pretrain x 5 finetune
        # seeds per arm, 10 runs (crossed: each finetune seed serves both arms; the SAC study put most of the spread
        # on finetune seeds, which cost no pretraining) for the paper's RAE (cube view only,
        # `rae-flown`) and CRL (the authors' loss form), short pretraining (300 steps of three views), 20 imitation
        # episodes with one validation at the end (the pilot's validations rose to episode 20, then were flat), one test
        # suite on 10 shared layouts, the positive control (the gate) and the random-encoder anchor 3 runs each:
        # what one 3-hour session of this 2-core machine fits beside the work around it (a stage here takes 1.5-2.5x
        # the time model's estimate; docs/cpu_study/REPORT.md). inv, decor and table 7's baselines are left out.
        "reproduce": {"preset": "cpu", "objectives": ["rae-flown", "crl"], "baselines": [],
                      "suites": ["generalisation"], "study_scenes": ["paper"],
                      "pretrain_seeds": [0, 1], "finetune_seeds": [0, 1, 2, 3, 4], "encoder_mode": "frozen",
                      "eval_episodes": 10, "eval_seeds": 1, "workers": 2, "jobs": 2, "anchor_runs": 3,
                      "sensitivity_last": False,
                      "pretrain": {"max_steps": 300, "batch_size": 64},
                      "finetune": {"algorithm": "dagger", "episodes": 20, "eval_every": 20, "eval_episodes": 4},
                      "baseline_finetune": {"episodes": 20, "updates_per_episode": 25, "batch_size": 32,
                                            "warmup_episodes": 2}},
    },
    "paper": {},
    # A powered study for one GPU node of 16 cores (docs/gpu.md): the cpu study's design at the paper's training
    # budget (the defaults: 150 finetune episodes x 400 updates, 20 pretrain epochs), sized from the pilot
    # (docs/cpu_study_sac/pilot/study.json) by between_runs.plan_from_pilot: 17 pretrain x 29 finetune seeds (493 runs
    # per arm) on 20 layouts is the quickest design, on the time model with its assumed GPU rates, whose main effect has
    # an expected 95 % half-width <= 3 pp (2.98 pp); the pilot's parts need at least 9 pretrain and 15 finetune seeds
    # whatever the rest. lr 3e-4 as in the pilot, a validation every 30 episodes (5 a run) for the best policy; 15
    # random-encoder runs: that arm's runs spread by ~19 pp (the cpu study's 3), and the world check wants its
    # mean within ~10 pp.
    "gpu": {
        "reproduce": {"preset": "gpu", "objectives": ["rae-flown", "crl"], "baselines": [],
                      "suites": ["generalisation"],
                      "pretrain_seeds": list(range(17)), "finetune_seeds": list(range(29)), "encoder_mode": "frozen",
                      "eval_episodes": 20, "anchor_runs": 15, "device": "cuda", "jobs": 16, "workers": 16,
                      "finetune": {"lr": 3e-4, "eval_every": 30, "eval_episodes": 8}},
    },
}
