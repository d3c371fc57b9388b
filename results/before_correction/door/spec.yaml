name: door
table: curve
base:
  noise: 0.01
  sensor: true
  interactions: 20480
  final_eval_episodes: 100
  final_eval_batch: 100
axes:
  agent:
  - gmm
  - sac
  - resgmm
  - sacgmm
  env:
  - door
  seed:
  - 0
  - 1
  - 2
  - 3
  - 4
exclude: []
