# The base GMM alone on every env, with and without the 1 cm observed-target noise: 3 seeds
# (each its own 100 episodes), vmapped per cell. Cells: env = 3 (noise and seed are vmapped).
name: gmm_calibration
table: table2
base:
  agent: gmm
  sensor: false
  final_eval_episodes: 100
axes:
  env: [peg, lever, door]
  noise: [0.0, 0.01]
  seed: [0, 1, 2]
