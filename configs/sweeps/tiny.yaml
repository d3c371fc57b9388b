# A sweep small enough for a CPU / CI: SAC-GMM and the GMM on the lever, sensor off, 2 seeds x
# 2 noise levels vmapped in each of the 2 cells. Episodes keep their full length (the demos
# that fit the skill need it); everything else is minimal.
name: tiny
table: plain
base:
  sensor: false
  num_envs: 2
  interactions: 16
  window: 4
  warmup: 4
  chunk_iterations: 2
  updates_per_iteration: 2
  buffer_capacity: 512
  eval_every: 8
  eval_episodes: 2
  final_eval_episodes: 4
  sac:
    hidden: [32, 32]
    batch_size: 16
axes:
  agent: [sacgmm, gmm]
  seed: [0, 1]
  noise: [0.01, 0.0]
  env: [lever]
