preset: cpu
world: study
out: /work/study
objectives:
- rae-flown
- crl
baselines: []
pretrain_seeds:
- 0
- 1
finetune_seeds:
- 0
- 1
- 2
- 3
- 4
anchors: true
anchor_runs: 3
secondary_runs: 1
selection: best
sensitivity_last: false
jobs: 2
torch_threads: 1
encoder_mode: frozen
suites:
- generalisation
study_scenes:
- paper
eval_episodes: 10
eval_seeds: 1
workers: 2
collect: {}
pretrain:
  max_steps: 300
  batch_size: 64
finetune:
  algorithm: dagger
  episodes: 20
  eval_every: 20
  eval_episodes: 4
baseline_finetune:
  episodes: 20
  updates_per_episode: 25
  batch_size: 32
  warmup_episodes: 2
evaluate: {}
dry_run: false
pilot: ''
beside: docs/cpu_study_sac
budget_h: 2.5
device: auto
backend: process
ray_address: null
