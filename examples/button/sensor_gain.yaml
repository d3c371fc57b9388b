# What the wrist depth camera adds on the button (examples/button): SAC-GMM with and without its
# sensor at 1 cm observed-target noise, 3 seeds vmapped per cell, each run's final 100 episodes
# paired with the base GMM's on the same episodes. Cells: sensor = 2. Sized for the 2-core CPU
# (18 min for both cells, shared, 2026-12-18): 2048 decisions at 16 envs, 32 x 32 depth images,
# 96-step episodes (the task's train.yaml; the expert presses in ~20 steps). Figures: README.md here.
#   python sweep.py examples/button/sensor_gain.yaml --out results/example_button --no-progress
name: example_button
table: plain
base:
  env: examples.button.env:make
  agent: sacgmm
  noise: 0.01
  num_envs: 16
  interactions: 2048
  final_eval_episodes: 100
axes:
  sensor: [true, false]
  seed: [0, 1, 2]
