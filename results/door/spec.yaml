name: door
table: curve
base:
  noise: 0.01
  interactions: 20480
  final_eval_episodes: 100
  final_eval_batch: 100
  eval_every: 2048
axes:
  agent:
  - gmm
  - sac
  - resgmm
  - sacgmm
  env:
  - door
  sensor:
  - false
  - true
  seed:
  - 0
  - 1
  - 2
  - 3
  - 4
exclude:
- agent: gmm
  sensor: true
