# Paper Table II: models x {peg, lever} x {no noise, noise 1 cm} x {sensor off, on}, 5 seeds,
# 20K interactions each. noise and seed are vmapped (10 runs per cell); agent, env and sensor
# are compiled: 3 learning agents x 2 envs x 2 sensor settings + the GMM per env = 14 cells.
# The GMM has no sensor to turn on (the paper's "x"), so its sensor-on cells are left out.
name: table2
table: table2
base:
  interactions: 20480
  final_eval_episodes: 100
  # GPU speed (RESULTS.md, Table II's time): every evaluation in calls of 100 episodes (one
  # compiled program; the 100 final / base-GMM ones in one call), and a 10-episode evaluation
  # every 2048 decisions (10 curve points) instead of 512.
  final_eval_batch: 100
  eval_every: 2048
axes:
  agent: [gmm, sac, resgmm, sacgmm]
  env: [peg, lever]
  sensor: [false, true]
  noise: [0.0, 0.01]
  seed: [0, 1, 2, 3, 4]
exclude:
  - {agent: gmm, sensor: true}
