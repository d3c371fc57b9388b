# SAC-GMM against the GMM it refines on all three envs (issue 5's result): observed-target
# noise 1 cm, sensor on (tactile / depth / RGB), 5 seeds vmapped per cell, 20K decisions,
# final success over 100 episodes. Cells (compiled): agent x env = 6.
name: sacgmm_vs_gmm
table: table1
base:
  noise: 0.01
  sensor: true
  interactions: 20480
  final_eval_episodes: 100
axes:
  agent: [sacgmm, gmm]
  env: [lever, peg, door]
  seed: [0, 1, 2, 3, 4]
