# Paper Table I: the four skill models on peg insertion and lever sliding, observed-target noise
# 1 cm, sensor on (tactile / depth), 5 seeds, final success over 100 episodes per run.
# (The paper's Table I numbers equal its Table II's no-noise, with-sensor columns; see table.md.)
# Cells (compiled): agent x env = 8; inside a cell the 5 seeds run as one vmapped program.
name: table1
table: table1
base:
  noise: 0.01
  sensor: true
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
  seed: [0, 1, 2, 3, 4]
