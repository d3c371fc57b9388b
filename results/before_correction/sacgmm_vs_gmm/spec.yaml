name: sacgmm_vs_gmm
table: table1
base:
  noise: 0.01
  sensor: true
  interactions: 20480
  final_eval_episodes: 100
axes:
  agent:
  - sacgmm
  - gmm
  env:
  - lever
  - peg
  - door
  seed:
  - 0
  - 1
  - 2
  - 3
  - 4
exclude: []
