# The door learning curve (paper Fig. 3c, there on the real robot): the four models on the
# simulated push door, with and without its eye-in-hand RGB camera, noise 1 cm, 5 seeds;
# curves.png is the result. The GMM has no sensor to turn on, so its sensor-on cell is left out.
name: door
table: curve
base:
  noise: 0.01
  interactions: 20480
  final_eval_episodes: 100
  final_eval_batch: 100    # one call for the 100 final episodes (GPU speed)
  eval_every: 2048         # a 10-episode evaluation every 2048 decisions: 10 curve points (GPU speed)
axes:
  agent: [gmm, sac, resgmm, sacgmm]
  env: [door]
  sensor: [false, true]
  seed: [0, 1, 2, 3, 4]
exclude:
  - {agent: gmm, sensor: true}
