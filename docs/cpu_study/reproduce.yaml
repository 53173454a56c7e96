preset: cpu
out: runs/cpu
objectives:
- rae-flown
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
study_scenes:
- paper
- hard
eval_episodes: 20
eval_seeds: 1
workers: 2
collect: {}
pretrain:
  max_steps: 300
  batch_size: 64
finetune:
  episodes: 80
  eval_every: 20
  eval_episodes: 4
baseline_finetune:
  episodes: 20
  updates_per_episode: 25
  batch_size: 32
  warmup_episodes: 2
evaluate: {}
dry_run: false
device: auto
