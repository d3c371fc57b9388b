# SAC-GMM: one decision per window of N=32 control steps changes the GMM (K=3).
window: 32
interactions: 4096
warmup: 256
updates_per_iteration: 16
eval_every: 512
# The last 8192 decisions, not the whole run (the paper's code kept 3e5): a buffer that keeps
# the early transitions lets the critic drift off the current policy and unlearn a skill it had
# (BENCHMARKS.md, "The last policy and the best-evaluated one").
buffer_capacity: 8192
checkpoint_every: 2048
delta:
  adapt_priors: true
  adapt_means: true
  adapt_covs: true
  prior_scale: 0.1
  mean_scale: 0.01
  cov_scale: 0.1
  # Beyond the paper: a 3-D shift shared by all components' positions (moves the attractor),
  # and the stable mode, which changes the SEDS parameters so the adapted system stays provably
  # stable (adapt.py); why: BENCHMARKS.md, "SAC-GMM's action space".
  adapt_attractor: true
  attractor_scale: 0.02
  stable: true
