name: lever_depth_label
table: plain
base:
  env: lever
  agent: sacgmm
  noise: 0.01
  sensor: true
  camera_mount: robot
  sac.error_prediction: 1.0
  interactions: 20480
  final_eval_episodes: 100
  final_eval_batch: 100
  eval_every: 2048
axes:
  seed:
  - 0
  - 1
  - 2
  - 3
  - 4
exclude: []
