name: sensor_gain
table: table2
base:
  agent: sacgmm
  noise: 0.01
  interactions: 4096
  final_eval_episodes: 100
axes:
  env:
  - peg
  - lever
  - door
  sensor:
  - true
  - false
  seed:
  - 0
  - 1
  - 2
exclude: []
