# Paper Table III: SAC with a dense (shaped) reward and 3x the interactions (60K) against
# SAC-GMM with the sparse reward (20K), on peg and lever, noise 1 cm, sensor on, 5 seeds.
# `model` is a bundle axis: each value sets agent, reward and budget together.
name: table3
table: table3
base:
  noise: 0.01
  sensor: true
  final_eval_episodes: 100
axes:
  model:
    - {agent: sac, reward: dense, interactions: 61440}
    - {agent: sacgmm, reward: sparse, interactions: 20480}
  env: [peg, lever]
  seed: [0, 1, 2, 3, 4]
