preset: cpu
out: runs/cpu_short
objectives:
- rae
- crl
baselines: []
pretrain_seeds:
- 0
- 1
- 2
finetune_seeds:
- 0
- 1
- 2
secondary_runs: 1
selection: best
sensitivity_last: true
jobs: 2
torch_threads: 1
encoder_mode: frozen
suites:
- generalisation
eval_episodes: 5
eval_seeds: 1
workers: 2
collect:
  episodes: 30
pretrain:
  max_steps: 50
  batch_size: 64
finetune:
  episodes: 10
  eval_every: 5
  eval_episodes: 2
  warmup_episodes: 2
  updates_per_episode: 400
baseline_finetune:
  episodes: 20
  updates_per_episode: 25
  batch_size: 32
  warmup_episodes: 2
evaluate: {}
dry_run: false
device: auto
