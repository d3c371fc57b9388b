# lever: env-specific defaults (noise sigma = 1 cm, sensor on, sparse reward)
noise: 0.01
sensor: true
reward: sparse
episode_steps: 300
# a demo from a file (--demos) must end this close to its target (m): the lever's end stop is ~6 cm from the handle's start
demo_tolerance: 0.1
# the depth encoder reads keypoints (spatial softmax, as the original code's tactile encoder):
# where the lever and the gripper lie in the view is what the correction needs, and with the
# default head 2 of 3 seeds' last policies fell below the GMM (BENCHMARKS.md, "The lever's depth camera")
sac:
  spatial_softmax: true
