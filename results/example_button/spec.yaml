name: example_button
table: plain
base:
  env: examples.button.env:make
  agent: sacgmm
  noise: 0.01
  num_envs: 16
  interactions: 2048
  episode_steps: 96
  image_size: 32
  final_eval_episodes: 100
axes:
  sensor:
  - true
  - false
  seed:
  - 0
  - 1
  - 2
exclude: []
