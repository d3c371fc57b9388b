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
  # Beyond the paper: stable: true changes the SEDS parameters (gating and attractor) so the
  # adapted system stays provably stable; adapt_attractor moves its equilibrium (adapt.py).
  stable: false
  adapt_attractor: false
  attractor_scale: 0.02
