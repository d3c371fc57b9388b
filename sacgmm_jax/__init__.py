"""sacgmm_jax: SAC-GMM skill learning and refinement in JAX.

Four parts, each importing only the ones before it (the envs live apart, in `envs/`):
  skill       GMM, EM, GMR, SEDS: the skill and how to fit it (jax, numpy only)
  rl          soft actor-critic, its networks, autoencoder and replay buffer (flax, optax)
  refine      SAC-GMM: SAC adapting the skill on an env, as one compiled program
  experiment  configs, the host loop, sweeps, tables, checkpoints (imported by nothing here)
"""
__version__ = "0.1.0"
