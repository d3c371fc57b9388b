"""sacgmm_jax: SAC-GMM skill learning and refinement in JAX.

Modules: `gmm` (the mixture pytree and densities), `gmr` (regression), `em` (fitting),
`seds` (stable dynamical systems), `ds` (rollouts), `demos` (demonstration handling),
and the SAC stack (`networks`, `autoencoder`, `replay`, `sac`).
"""
__version__ = "0.1.0"
