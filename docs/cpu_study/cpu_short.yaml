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
# - finetune.episodes 100 -> 10 (2 of them warm-up, 5 in the preset) at 400 updates each: 4,000 SAC updates per run
#   against 40,000. The policies stop very early on their learning curves (success rates far below the preset's), so
#   this run measures how such young policies generalise, and says little about trained ones.
# - finetune validation every 5 episodes (after 0, 5 and 10) on 2 episodes (one clear, one rain), not every 20 on 4.
# - eval_episodes 25 -> 5 test layouts per scene: the within-run error grows (~7 pp instead of ~2.5 pp at 8 UAVs),
#   which the two-level interval carries.
# Two earlier attempts (20 and 12 finetune episodes, 8 and 6 layouts) were stopped once the machine, shared with five
# other engineers' test suites (load ~10 on 2 cores), ran their first stages 3-5x slower than the time model; their
# collection and pretraining stages are the same settings, and their outputs were kept and reused.
collect:
  episodes: 30
pretrain:
  max_steps: 50
  batch_size: 64
finetune:
  episodes: 10
  warmup_episodes: 2
  updates_per_episode: 400
  eval_every: 5
  eval_episodes: 2
eval_episodes: 5
