# SAC acts on velocities at every control step: a decision is one env step, so the budget
# counts env steps (the paper's Table III gives dense-reward SAC 3x SAC-GMM's interactions).
interactions: 16384
warmup: 1024
updates_per_iteration: 8
eval_every: 2048
checkpoint_every: 8192
demo_episodes: 20
