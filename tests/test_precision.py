"""Every float32 matmul of the skill (EM, SEDS, GMR, stability, the agent's mixture change) and
of the sensor images is full precision. A GPU's default is TF32 (10 mantissa bits): it moved
SEDS past its stability bound, GMR off SEDS's field and the cameras' rays by 1e-4 (H100,
2026-12-23; BENCHMARKS.md, "Float32 precision on the GPU"). The check reads the traced programs,
so the CPU, which has no TF32, still catches a new matmul that lacks it. The networks and the
physics keep the platform's default (their speed is what the GPU is for)."""
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from sacgmm_jax.refine import adapt, skill_fit
from sacgmm_jax.skill import em, gmr, seds, stability
from sacgmm_jax.skill.gmm import Gmm

HIGHEST = jax.lax.Precision.HIGHEST


def _dot_precisions(jaxpr) -> list:
    """The `precision` of every dot_general in a (closed) jaxpr and all its sub-jaxprs."""
    out = []

    def walk(j):
        for eqn in j.eqns:
            if eqn.primitive.name == "dot_general":
                out.append(eqn.params["precision"])
            for value in eqn.params.values():
                for v in value if isinstance(value, (tuple, list)) else (value,):
                    if hasattr(v, "eqns"):
                        walk(v)
                    elif hasattr(v, "jaxpr") and hasattr(v.jaxpr, "eqns"):
                        walk(v.jaxpr)

    walk(jaxpr.jaxpr if hasattr(jaxpr, "jaxpr") else jaxpr)
    return out


def assert_full_precision(fn, *args):
    precisions = _dot_precisions(jax.make_jaxpr(fn)(*args))
    assert precisions, "no matmul traced: the check would pass vacuously"
    bad = [p for p in precisions if p is None or any(q != HIGHEST for q in np.atleast_1d(p))]
    assert not bad, f"{len(bad)} of {len(precisions)} matmuls not in full float32: {bad[:3]}"


def _joint(key, k=3, d=3) -> Gmm:
    """A random SEDS skill as a joint (x, xdot) mixture."""
    keys = jax.random.split(key, 7)
    n = lambda i, shape: jax.random.normal(keys[i], shape)  # noqa: E731
    params = seds.SedsParams(logits=n(0, (k,)), means=n(1, (k, d)), chol_raw=n(2, (k, d, d)), b=n(3, (k, d, d)),
                             w=n(4, (k, d, d)), noise_raw=n(5, (k, d, d)), lyap_raw=n(6, (d, d)))
    return seds.to_gmm(seds.constrain(params, 0.1, learn_lyapunov=True))


def test_the_skill_computes_in_full_float32():
    key = jax.random.key(0)
    x = jax.random.normal(key, (40, 3))
    xdot, mask = -x, jnp.ones(40, bool)
    assert_full_precision(functools.partial(seds.fit_seds_jit, n_components=2, learn_lyapunov=True, max_iter=3,
                                            em_restarts=1, em_max_iter=3), key, x, xdot, mask)
    assert_full_precision(functools.partial(em.fit_em_jit, n_components=2, n_restarts=1, max_iter=3),
                          key, x, jnp.ones(40))
    joint = _joint(key)
    assert_full_precision(lambda g: stability.linear_maps(g), joint)
    cond = skill_fit.condition(joint)
    skill = skill_fit.Skill(gmm=joint, goal_offset=jnp.zeros(3))
    assert_full_precision(lambda g, p: skill_fit.velocity(skill_fit.condition(g), skill, p, jnp.zeros(3)),
                          joint, x[0])
    assert_full_precision(lambda c, p: gmr.predict_cov(c, p)[1], cond, x[0])
    cfg = adapt.DeltaConfig()
    action = jnp.zeros(adapt.action_dim(3, 6, cfg))
    assert_full_precision(lambda g, a: adapt.apply_delta(g, a, cfg).covariances, joint, action)


@pytest.mark.parametrize("name", ["peg", "lever", "door"])
def test_the_sensor_image_computes_in_full_float32(name):
    env = envs.make(name)
    state = jax.eval_shape(env.reset, jax.random.key(0))
    assert_full_precision(env.sensor_image, state)
