# Paper Table III: SAC with a dense (shaped) reward and 3x the interactions (60K) against
# SAC-GMM with the sparse reward (20K), on peg and lever, noise 1 cm, sensor on, 5 seeds.
# `model` is a bundle axis: each value sets agent, reward and budget together.
name: table3
table: table3
base:
  noise: 0.01
  sensor: true
  final_eval_episodes: 100
  # GPU speed (RESULTS.md, Table II's time): every evaluation in calls of 100 episodes (one
  # compiled program; the 100 final / base-GMM ones in one call), and a 10-episode evaluation
  # every 2048 decisions (10 curve points) instead of 512.
  final_eval_batch: 100
  eval_every: 2048
axes:
  model:
    - {agent: sac, reward: dense, interactions: 61440}
    - {agent: sacgmm, reward: sparse, interactions: 20480}
  env: [peg, lever]
  seed: [0, 1, 2, 3, 4]
