# Res-GMM: SAC adds residual_scale * max_speed * action to the GMM velocity at every step.
interactions: 16384
warmup: 1024
updates_per_iteration: 8
eval_every: 2048
checkpoint_every: 8192
# 0.3, not the original code's 0.1: 0.1 helps the lever (no unlearning) but cannot correct the
# peg's 1 cm error (BENCHMARKS.md, "Res-GMM's residual scale").
residual_scale: 0.3
