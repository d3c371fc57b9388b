# Why the lever's depth camera adds little (Table II: 46 -> 50% with noise): the RL half is not
# the limit (the true target error in the state instead of the image: 70%, 81% with the
# attractor shift alone; CPU, 4096 decisions) and the image holds the error (a supervised probe:
# 2-3 mm), so the question is the representation SAC learns (BENCHMARKS.md, "The lever's depth
# image"). Every variant changes array values only, so all runs are one compiled cell: the
# autoencoder's rate (on the CPU 3e-3 beat the default 1e-3 on 3 of 3 seeds, 1e-4 was far
# worse), the attractor shift as the only action (the priors', means' and covariances'
# scales set to 0), and the state-prediction loss on the latent (`sac.state_prediction`; offline
# it cut what the latent misses of the target error by 25-40%, in a 4096-decision CPU run it did not
# help: BENCHMARKS.md, "What the lever's latent holds"). 21 runs in one cell.
# (Those figures are of the lever's old 20 mm pads and side camera; the sweep runs on the current
# scene, downward camera, with the lever's keypoint encoder, configs/envs/lever.yaml.)
name: lever_depth
table: plain
base:
  env: lever
  agent: sacgmm
  noise: 0.01
  sensor: true
  interactions: 20480
  final_eval_episodes: 100
  final_eval_batch: 100
  eval_every: 2048
axes:
  variant:
    - {sac.ae_lr: 1.0e-3}
    - {sac.ae_lr: 3.0e-3}
    - {sac.ae_lr: 1.0e-2}
    - {delta.prior_scale: 0.0, delta.mean_scale: 0.0, delta.cov_scale: 0.0}
    - {delta.prior_scale: 0.0, delta.mean_scale: 0.0, delta.cov_scale: 0.0, sac.ae_lr: 3.0e-3}
    - {sac.state_prediction: 0.01, sac.ae_lr: 3.0e-3}
    - {sac.state_prediction: 0.1, sac.ae_lr: 3.0e-3}
  seed: [0, 1, 2]
