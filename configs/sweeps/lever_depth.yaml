# Whether a camera carried by the robot lets SAC-GMM use depth on the lever at the paper's budget
# (GPU): the depth cell of Table II (the world-fixed camera: 51.6 +- 8.1% against 51.0 +- 6.8%
# without depth, same seeds and episodes) with the camera on the robot's base instead, whose image
# shows the observation error itself (a supervised probe reads it to 2-3 mm, and told that well
# SAC-GMM reached 78 +- 14% at 4096 decisions on the CPU; BENCHMARKS.md, "The lever's depth
# camera"). Compare per seed with Table II's lever no-depth cell at 1 cm (the final episodes do
# not depend on the camera).
name: lever_depth
table: plain
base:
  env: lever
  agent: sacgmm
  noise: 0.01
  sensor: true
  camera_mount: robot
  interactions: 20480
  final_eval_episodes: 100
  final_eval_batch: 100
  eval_every: 2048
axes:
  seed: [0, 1, 2, 3, 4]
