"""No axis of the observed-target error may be recoverable from the agent's non-image input.

For each env, many resets at 1 cm noise; the SAC state the trainer builds (`refine.agents.sac_obs`,
time-aware, without the image) is regressed onto the error (observed - true target) with a cubic
polynomial ridge fitted on part of the resets. The held-out R^2 must stay below 0.05 on every axis.
A positive control runs the same regression on a state that also holds the pose itself (whose
placement prior reveals part of the error) and must find it, so the regression is strong enough to
catch a leak.
"""
from __future__ import annotations

import itertools

import jax
import numpy as np
import pytest

import envs
from sacgmm_jax.refine import agents

N_FIT, N_TEST = 900, 600


def _poly3(x: np.ndarray) -> np.ndarray:
    cols = [np.ones(len(x))]
    for degree in (1, 2, 3):
        for idx in itertools.combinations_with_replacement(range(x.shape[1]), degree):
            cols.append(np.prod(x[:, idx], axis=1))
    return np.stack(cols, axis=1)


def heldout_r2(x: np.ndarray, y: np.ndarray, ridge: float = 1e-3, n_fit: int = N_FIT) -> np.ndarray:
    """Per-output R^2 on the rows after the first n_fit of a cubic ridge regression fitted on those."""
    keep = x[:n_fit].std(0) > 1e-9             # constant columns (the clock at reset) carry nothing
    x = x[:, keep]
    mu, sd = x[:n_fit].mean(0), x[:n_fit].std(0)
    f = _poly3((x - mu) / sd)
    a, b = f[:n_fit], f[n_fit:]
    w = np.linalg.solve(a.T @ a + ridge * n_fit * np.eye(a.shape[1]), a.T @ y[:n_fit])
    resid = y[n_fit:] - b @ w
    return 1.0 - (resid ** 2).sum(0) / ((y[n_fit:] - y[n_fit:].mean(0)) ** 2).sum(0)


@pytest.fixture(scope="module", params=["peg", "lever", "door"])
def resets(request):
    env = envs.make(request.param, target_noise=0.01, sensor=False)
    keys = jax.random.split(jax.random.key(7), N_FIT + N_TEST)
    states = jax.jit(jax.vmap(env.reset))(keys)
    obs = jax.vmap(lambda s: agents.sac_obs(env, s, with_image=False, time_aware=True))(states)
    error = np.asarray(states.obs["target"] - states.info["target_true"], np.float64)
    return request.param, np.asarray(obs["state"], np.float64), np.asarray(states.obs["pose"], np.float64), error


def test_the_agent_state_at_reset_says_nothing_about_the_error(resets):
    name, state, _, error = resets
    assert np.all(error.std(0) > 0.008), f"{name}: the noise is not drawn on every axis"
    r2 = heldout_r2(state, error)
    assert np.all(r2 < 0.05), f"{name}: held-out R^2 of the error from the agent's state {np.round(r2, 3)}"


def test_the_regression_finds_a_leak_where_there_is_one(resets):
    # The pose itself = observed target + start offset, so with the relative pose it gives the
    # observed target, whose bounded placement range (the board / handle height +-2 cm) leaks z.
    name, state, pose, error = resets
    r2 = heldout_r2(np.concatenate([state, pose], axis=1), error)
    assert r2[2] > 0.15, f"{name}: the control regression missed the height leak, R^2 {np.round(r2, 3)}"
