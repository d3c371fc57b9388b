name: gmm_calibration
table: table2
base:
  agent: gmm
  sensor: false
  final_eval_episodes: 100
axes:
  env:
  - peg
  - lever
  - door
  noise:
  - 0.0
  - 0.01
  seed:
  - 0
  - 1
  - 2
exclude: []
