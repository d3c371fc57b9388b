# SAC-GMM: one decision per window of N=32 control steps changes the GMM (K=3).
window: 32
interactions: 4096
warmup: 256
updates_per_iteration: 16
eval_every: 512
checkpoint_every: 2048
delta:
  adapt_priors: true
  adapt_means: true
  adapt_covs: true
  prior_scale: 0.1
  mean_scale: 0.01
  cov_scale: 0.1
  # Beyond the paper (BENCHMARKS.md, "SAC-GMM on the lever"): a 3-D shift shared by all
  # components' positions (moves the attractor), and the stable mode, which applies the change
  # to the SEDS parameters (gating and attractor) so the adapted system stays provably stable
  # (adapt.py). On the lever at 4096 decisions this beat the GMM on 2 of 3 seeds, the free
  # mode with the shift on 1 of 2, the paper's action (both false) on none.
  adapt_attractor: true
  attractor_scale: 0.02
  stable: true
# The episode clock in the SAC state, the time limit terminal (TrainConfig.time_aware).
time_aware: true
