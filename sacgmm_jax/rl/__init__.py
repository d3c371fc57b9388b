"""Soft actor-critic with an optional image autoencoder, as pure functions.

Knows nothing of envs or skills.
  networks         actor, twin critic, the tanh-Gaussian policy
  autoencoder      the image encoder / decoder and the reconstruction loss
  losses           the soft Bellman target and the critic, actor and temperature losses
  sac              config, state, init, act and the gradient update
  replay           a fixed-size replay buffer in arrays
  single_env_loop  act / step / store / update for one functional env (Pendulum)
"""
