# The door learning curve (paper Fig. 3c, there on the real robot): the four models on the
# simulated push door with its RGB camera, noise 1 cm, 5 seeds; curves.png is the result.
name: door
table: curve
base:
  noise: 0.01
  sensor: true
  interactions: 20480
  final_eval_episodes: 100
  final_eval_batch: 100    # one call for the 100 final episodes (GPU speed)
axes:
  agent: [gmm, sac, resgmm, sacgmm]
  env: [door]
  seed: [0, 1, 2, 3, 4]
