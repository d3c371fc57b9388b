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
  # Beyond the paper's action: one more change of the means, a 3-D shift shared by all
  # components' positions (moves the attractor). With it SAC-GMM beat the GMM on the lever
  # within 4096 decisions, without it not (BENCHMARKS.md); false gives the paper's action.
  adapt_attractor: true
  attractor_scale: 0.02
  # stable: true changes the SEDS parameters instead (gating and attractor), so the adapted
  # system stays provably stable (adapt.py).
  stable: false
