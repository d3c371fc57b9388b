"""MJX environments for the three SAC-GMM skills: peg insertion, lever sliding, door opening.

`env = envs.make("peg", target_noise=0.0)`; `state = env.reset(key)`;
`state = env.step(state, action)`. `REGISTRY` below is the table of names; `register` adds one
(a test env, say).
"""
import contextlib as _contextlib
import io as _io

# MJX prints "Failed to import warp" twice when warp-lang is absent; the envs' default physics is
# MJX's JAX implementation, which needs no warp, so the first import of mujoco.mjx is kept quiet.
with _contextlib.redirect_stdout(_io.StringIO()):
    from mujoco import mjx as _mjx  # noqa: F401

from envs.base import EnvConfig, MjxEnv, State, make, model_digest, names, register
from envs.door import DoorConfig, DoorEnv
from envs.lever import LeverConfig, LeverEnv
from envs.peg import PegConfig, PegEnv

REGISTRY = {"peg": PegEnv, "lever": LeverEnv, "door": DoorEnv}
for _name, _factory in REGISTRY.items():
    register(_name, _factory)

__all__ = [
    "DoorConfig", "DoorEnv", "EnvConfig", "LeverConfig", "LeverEnv", "MjxEnv", "PegConfig", "PegEnv", "REGISTRY",
    "State", "make", "model_digest", "names", "register",
]
