"""`pytest --physics warp` builds every env of the tests on MJX's Warp implementation (warp-lang
needed), so the env tests check Warp against C MuJoCo as they check the JAX implementation.

The suite compiles afresh and keeps no compiled programs (train.py's and sweep.py's compile
cache is off here; tests/test_cli.py turns it on in the subprocesses that test it)."""
import os

os.environ.setdefault("JAX_ENABLE_COMPILATION_CACHE", "false")


def pytest_addoption(parser):
    parser.addoption("--physics", default="jax", choices=("jax", "warp"),
                     help="MJX implementation of every env the tests build (default jax)")


def pytest_configure(config):
    if config.getoption("--physics") == "warp":
        from envs import base

        plain = base.replace_config

        def replace_config(cfg, **overrides):
            overrides.setdefault("physics", "warp")
            return plain(cfg, **overrides)

        base.replace_config = replace_config
