"""MJX environments for the three SAC-GMM skills: peg insertion, lever sliding, door opening.

`env = envs.make("peg", target_noise=0.0)`; `state = env.reset(key)`;
`state = env.step(state, action)`.
"""
from envs.base import EnvConfig, MjxEnv, State, make, names, register

__all__ = ["EnvConfig", "MjxEnv", "State", "make", "names", "register"]
