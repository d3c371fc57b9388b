# What the sensor adds on envs where only the sensor can reveal the target's observation error:
# SAC-GMM with and without its sensor (tactile / depth / RGB) at 1 cm noise, 3 seeds vmapped per
# cell, 4096 decisions, 100 final episodes paired with the base GMM's. Cells: env x sensor = 6;
# run one env at a time on a CPU (`--only env=peg`).
name: sensor_gain
table: table2
base:
  agent: sacgmm
  noise: 0.01
  interactions: 4096
  final_eval_episodes: 100
axes:
  env: [peg, lever, door]
  sensor: [true, false]
  seed: [0, 1, 2]
