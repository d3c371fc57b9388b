name: table3
table: table3
base:
  noise: 0.01
  sensor: true
  final_eval_episodes: 100
  final_eval_batch: 100
  eval_every: 2048
axes:
  model:
  - agent: sac
    reward: dense
    interactions: 61440
  - agent: sacgmm
    reward: sparse
    interactions: 20480
  env:
  - peg
  - lever
  seed:
  - 0
  - 1
  - 2
  - 3
  - 4
exclude: []
