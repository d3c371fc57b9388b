"""The skill: Gaussian mixtures over (x, xdot), fitted by EM or SEDS, read out by GMR.

Pure JAX and numpy; knows nothing of RL, envs or experiments.
  gmm           the mixture pytree (Cholesky factors), densities, responsibilities
  em            EM fitting (`fit_em` on the host, `fit_em_jit` the jitted core)
  gmr           Gaussian mixture regression: `condition` once, `predict` per query
  seds          stable estimator of dynamical systems (`fit_seds` / `fit_seds_jit`)
  stability     checks of a fitted system's global asymptotic stability
  ds            rollouts of a first-order dynamical system
  metrics       trajectory-reproduction errors (swept error area, DTW, ...)
  trajectories  the `Demos` pytree: demonstrations as padded arrays, and the LASA set
"""
