# The lever's depth cell of Table II with the robot-carried camera and a simulation-only label
# teaching its encoder (`sac.error_prediction`, a departure from the paper): the observed
# target's error, which the linear head learns to read off the image latent; actor and critic
# never see it. Without the label the same view gives 42.2 +- 16.1% against 51.0 +- 6.8% without
# depth (results/lever_depth/, H200, 2026-12-25); with it, on the CPU at 4096 decisions,
# 77.0 +- 10.4% against 42.3 +- 15.0% (BENCHMARKS.md, "The lever's depth camera"). Compare per
# seed with Table II's lever no-depth cell at 1 cm (the final episodes do not depend on the camera).
name: lever_depth_label
table: plain
base:
  env: lever
  agent: sacgmm
  noise: 0.01
  sensor: true
  camera_mount: robot
  sac.error_prediction: 1.0
  interactions: 20480
  final_eval_episodes: 100
  final_eval_batch: 100
  eval_every: 2048
axes:
  seed: [0, 1, 2, 3, 4]
