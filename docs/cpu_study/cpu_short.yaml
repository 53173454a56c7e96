# The cpu study shortened to about an hour of a busy 2-core machine, keeping its design: 3 pretrain x 3 finetune
# seeds per arm for RAE and CRL, validation on seen scenes with a policy kept per validation, the generalisation
# suite (cube, unseen shapes, no obstacles) on shared test layouts, best and last policies, --jobs 2.
#
#   crl reproduce --preset cpu --config docs/cpu_study/cpu_short.yaml --out runs/cpu_short --jobs 2
#
# What it cuts against `--preset cpu` (the 2.5-hour design), and why: the session had one hour of a machine shared
# with five other engineers, and runs are what the answer needs, so every cut is inside a run.
# - collect.episodes 60 -> 30: half the paired dataset (pretraining sees each row ~once at 50 steps anyway).
# - pretrain.max_steps 400 -> 50 (batch 64): encoders trained an eighth as long; their probes say how far they got.
# - finetune.episodes 100 -> 20 (5 of them warm-up) at 300 updates per episode (400 in the preset): ~6,000 SAC
#   updates per run against 40,000; policies stop early on their learning curves, so success rates are lower than
#   the preset's would be, and the selected checkpoint is often the last.
# - finetune validation every 5 episodes on 2 episodes (one clear, one rain) instead of every 20 on 4.
# - eval_episodes 25 -> 8 test layouts per scene: the within-run error grows (~4 pp instead of ~2.5 pp at 8 UAVs),
#   which the two-level interval carries; between-run spread, which dominates, is untouched.
collect:
  episodes: 30
pretrain:
  max_steps: 50
  batch_size: 64
finetune:
  episodes: 20
  updates_per_episode: 300
  eval_every: 5
  eval_episodes: 2
eval_episodes: 8
