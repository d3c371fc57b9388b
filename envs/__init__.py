"""MJX environments for the three SAC-GMM skills: peg insertion, lever sliding, door opening.

`env = envs.make("peg", target_noise=0.0)`; `state = env.reset(key)`;
`state = env.step(state, action)`.
"""
from envs.base import EnvConfig, MjxEnv, State, make, model_digest, names, register
from envs import peg  # noqa: F401  (registers "peg")
from envs.peg import PegConfig, PegEnv
from envs import lever, door  # noqa: F401  (registers "lever", "door")
from envs.door import DoorConfig, DoorEnv
from envs.lever import LeverConfig, LeverEnv

__all__ = [
    "DoorConfig", "DoorEnv", "EnvConfig", "LeverConfig", "LeverEnv", "MjxEnv", "PegConfig", "PegEnv", "State",
    "make", "model_digest", "names", "register",
]
