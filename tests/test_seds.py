"""SEDS: stability by construction, closed forms, GMR equivalence, fits on LASA shapes."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.linalg import expm
from scipy.stats import multivariate_normal

from sacgmm_jax._compat import full_float32
from sacgmm_jax.skill import trajectories as D
from sacgmm_jax.skill import ds, metrics as ds_metrics, gmr, seds, stability
from sacgmm_jax.skill.gmm import Gmm, to_gmr

SHAPES = ("Angle", "Sine", "CShape")
K_LASA = 5
EPS_LASA = 0.1  # contraction margin (1/s)


def _random_params(key, k, d, scale=1.5):
    keys = jax.random.split(key, 7)
    n = lambda i, shape: scale * jax.random.normal(keys[i], shape)  # noqa: E731
    return seds.SedsParams(
        logits=n(0, (k,)), means=n(1, (k, d)), chol_raw=n(2, (k, d, d)), b=n(3, (k, d, d)),
        w=n(4, (k, d, d)), noise_raw=n(5, (k, d, d)), lyap_raw=n(6, (d, d)),
    )


def test_random_raw_parameters_are_stable():
    eps, k_max, n_keys = 0.05, 5, 16

    @full_float32  # the check's own P A: in TF32 (a GPU's default) it is off by ~1e-3 of |A|
    def worst(key, sample_key, k, d, learn_lyapunov):
        # K = k as a k_max model whose extra components have prior exactly 0 (one compilation per d).
        params = _random_params(key, k_max, d)
        params = params.replace(logits=jnp.where(jnp.arange(k_max) < k, params.logits, -jnp.inf))
        model = seds.constrain(params, eps, learn_lyapunov)
        pa = model.lyapunov[None] @ model.a
        max_eig = jnp.linalg.eigvalsh(0.5 * (pa + jnp.swapaxes(pa, -1, -2)))[:, -1].max()
        x = 4.0 * jax.random.normal(sample_key, (200, d))
        f = jax.vmap(lambda xi: seds.velocity(model, xi))(x)
        vdot = jnp.einsum("ni,ij,nj->n", x, model.lyapunov, f)
        return max_eig, jnp.max(vdot / jnp.sum(x * x, axis=-1))

    @jax.jit
    def all_cases(keys, sample_keys, ks, d_ref):
        d = d_ref.shape[0]
        return [jax.vmap(lambda a, b, k: worst(a, b, k, d, lyap))(keys, sample_keys, ks) for lyap in (False, True)]

    ks = jnp.repeat(jnp.arange(1, k_max + 1), n_keys)
    for d in (2, 3):
        keys = jax.random.split(jax.random.key(d), len(ks))
        sample_keys = jax.random.split(jax.random.key(100 + d), len(ks))
        for max_eig, max_rate in all_cases(keys, sample_keys, ks, jnp.zeros(d)):
            assert np.all(np.asarray(max_eig) <= -eps * (1 - 1e-3)), (d, np.asarray(max_eig).max())
            assert np.all(np.asarray(max_rate) < 0), (d, np.asarray(max_rate).max())
        # One report through the public checker as well (P = I for d = 2, a learned P for d = 3).
        model = seds.constrain(_random_params(jax.random.key(d), 5, d), eps, learn_lyapunov=d == 3)
        report = stability.check_stability(model, key=jax.random.key(0))
        assert report.stable and report.n_samples == 1000, str(report)
        assert str(report).startswith("stable: all sym(A_k)" if d == 2 else "stable: all sym(P A_k)")


def test_velocity_closed_form_and_joint_blocks():
    rng = np.random.default_rng(0)
    model = seds.constrain(_random_params(jax.random.key(3), 3, 2), 0.1)
    x = rng.normal(size=2)
    pri, mu = np.exp(np.asarray(model.log_priors)), np.asarray(model.means)
    cov = np.asarray(model.chol @ jnp.swapaxes(model.chol, -1, -2))
    dens = np.array([pri[k] * multivariate_normal(mu[k], cov[k]).pdf(x) for k in range(3)])
    h = dens / dens.sum()
    want = sum(h[k] * np.asarray(model.a[k]) @ x for k in range(3))
    np.testing.assert_allclose(seds.velocity(model, jnp.asarray(x, jnp.float32)), want, rtol=1e-4, atol=1e-6)

    joint = seds.to_gmm(model)
    a = np.asarray(model.a)
    noise = np.asarray(model.noise_chol @ jnp.swapaxes(model.noise_chol, -1, -2))
    jc = np.asarray(joint.covariances)
    for k in range(3):
        np.testing.assert_allclose(jc[k, :2, :2], cov[k], rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(jc[k, 2:, :2], a[k] @ cov[k], rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(jc[k, 2:, 2:], a[k] @ cov[k] @ a[k].T + noise[k], rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(np.asarray(joint.means[k, 2:]), a[k] @ mu[k], rtol=1e-5, atol=1e-5)


def test_likelihood_objective_matches_scipy():
    rng = np.random.default_rng(1)
    model = seds.constrain(_random_params(jax.random.key(4), 3, 2, scale=1.0), 0.1)
    x, xdot = rng.normal(size=(20, 2)), rng.normal(size=(20, 2))
    mask = np.r_[np.ones(15, bool), np.zeros(5, bool)]
    got = seds.objective_value(model, jnp.asarray(x, jnp.float32), jnp.asarray(xdot, jnp.float32),
                               jnp.asarray(mask), "likelihood")
    joint = seds.to_gmm(model)
    pri, mu, cov = np.exp(np.asarray(joint.log_priors)), np.asarray(joint.means), np.asarray(joint.covariances)
    z = np.concatenate([x, xdot], axis=1)[:15]
    dens = sum(pri[k] * multivariate_normal(mu[k], cov[k]).pdf(z) for k in range(3))
    np.testing.assert_allclose(got, -np.mean(np.log(dens)), rtol=1e-4)
    with pytest.raises(ValueError, match="unknown objective 'mae'"):
        seds.objective_value(model, jnp.asarray(x), jnp.asarray(xdot), jnp.asarray(mask), "mae")


@pytest.mark.parametrize("d", [2, 3])
def test_gmr_on_joint_gmm_equals_seds_velocity(d):
    model = seds.constrain(_random_params(jax.random.key(5 + d), 4, d, scale=1.0), 0.1, learn_lyapunov=True)
    x = jax.random.normal(jax.random.key(0), (30, d))
    f = jax.jit(jax.vmap(lambda xi: seds.velocity(model, xi)))(x)
    joint = seds.to_gmm(model)
    cond = gmr.condition(joint, tuple(range(d)), tuple(range(d, 2 * d)))
    np.testing.assert_allclose(jax.vmap(lambda xi: gmr.predict(cond, xi))(x), f, rtol=1e-4, atol=2e-4)
    # ... and the reference `gmr` package on the same joint mixture.
    ref = to_gmr(joint).predict(np.arange(d), np.asarray(x, np.float64))
    np.testing.assert_allclose(ref, f, rtol=1e-3, atol=1e-4)
    # A batch of models under vmap gives each model's own field.
    models = jax.tree.map(lambda a, b: jnp.stack([a, b]), model, seds.constrain(_random_params(
        jax.random.key(99), 4, d, scale=1.0), 0.1, learn_lyapunov=True))
    fb = jax.vmap(lambda m: jax.vmap(lambda xi: seds.velocity(m, xi))(x))(models)
    np.testing.assert_allclose(fb[0], f, rtol=1e-5, atol=1e-6)


def test_check_stability_on_generic_gmm():
    model = seds.constrain(_random_params(jax.random.key(6), 3, 2, scale=1.0), 0.2)
    joint = seds.to_gmm(model)
    rep = stability.check_stability(joint, key=jax.random.key(1), offset_tol=1e-4)
    assert rep.stable and rep.source == "gmm" and "origin is an equilibrium" in str(rep)
    seds_rep = stability.check_stability(model, key=jax.random.key(1))
    np.testing.assert_allclose(rep.max_sym_eig, seds_rep.max_sym_eig, rtol=1e-3, atol=1e-4)
    # Shift every velocity mean: the origin is no longer an equilibrium.
    shifted = Gmm(joint.log_priors, joint.means.at[:, 2:].add(1.0), joint.chol)
    rep = stability.check_stability(shifted, key=jax.random.key(1))
    assert not rep.stable and not rep.origin_is_equilibrium
    assert "origin is not an equilibrium" in str(rep) and str(rep).startswith("NOT shown stable")
    # An expanding linear map is caught by its eigenvalue and on the samples.
    expanding = Gmm(joint.log_priors[:1] * 0, jnp.zeros((1, 4)), jnp.eye(4)[None].at[0, 2:, :2].set(jnp.eye(2)))
    rep = stability.check_stability(expanding, samples=jnp.array([[1.0, 0.0], [0.0, -2.0]]))
    np.testing.assert_allclose(rep.max_sym_eig, [1.0], rtol=1e-5)
    assert rep.n_decreasing == 0 and "1/1 sym(A_k) not negative definite" in str(rep)
    with pytest.raises(ValueError, match="even dimension"):
        stability.check_stability(Gmm(jnp.zeros(1), jnp.zeros((1, 3)), jnp.eye(3)[None]), key=jax.random.key(0))
    with pytest.raises(ValueError, match=r"samples \(N, d\) or a PRNG key"):
        stability.check_stability(model)
    with pytest.raises(ValueError, match=r"samples must have shape \(N, 2\)"):
        stability.check_stability(model, samples=jnp.zeros((5, 3)))


def test_fit_recovers_linear_system_and_ignores_padding():
    # xdot = A x along trajectories of a stable spiral; SEDS with K=1 must recover A.
    a_true = np.array([[-1.0, 2.0], [-2.0, -0.5]])
    starts = np.array([[2.0, 0.0], [0.0, -2.0], [-1.5, 1.5]])
    x = np.concatenate([np.stack([expm(a_true * t) @ s for t in np.linspace(0, 3, 40)]) for s in starts])
    xdot = x @ a_true.T
    pad = np.full((16, 2), np.nan)  # junk in the padding must not matter
    mask = np.r_[np.ones(len(x), bool), np.zeros(16, bool)]
    model, info = seds.fit_seds(jax.random.key(0), np.r_[x, pad], np.r_[xdot, pad], 1, mask=mask, eps=0.1,
                                max_iter=200)
    np.testing.assert_allclose(np.asarray(model.a[0]), a_true, atol=1e-3)
    assert bool(info.converged) and float(info.loss) < 1e-8
    assert model.a.dtype == jnp.float32  # handed back in the default dtype


def test_lbfgs_loop_finds_rosenbrock_minimum_and_stops_early():
    def rosenbrock(p):
        return (1.0 - p["x"]) ** 2 + 100.0 * (p["y"] - p["x"] ** 2) ** 2

    run = jax.jit(lambda p0: seds.lbfgs_minimise(rosenbrock, p0, max_iter=500, tol=1e-12, gtol=1e-5))
    params, (loss, loss0, n_iter, gnorm, converged) = run({"x": jnp.asarray(-1.2), "y": jnp.asarray(1.0)})
    np.testing.assert_allclose([params["x"], params["y"]], [1.0, 1.0], atol=1e-3)
    assert float(loss) < 1e-6 < float(loss0)
    assert bool(converged) and 10 < int(n_iter) < 500  # stopped on tol / gtol, not on the cap
    _, (_, _, n_capped, _, capped) = jax.jit(
        lambda p0: seds.lbfgs_minimise(rosenbrock, p0, max_iter=5, tol=0.0, gtol=0.0)
    )({"x": jnp.asarray(-1.2), "y": jnp.asarray(1.0)})
    assert int(n_capped) == 5 and not bool(capped)


def test_bad_fit_inputs_raise():
    x = np.random.default_rng(0).normal(size=(10, 2))
    with pytest.raises(ValueError, match="n_components=11 is larger than the number of points \\(10\\)"):
        seds.fit_seds(jax.random.key(0), x, x, 11)
    with pytest.raises(ValueError, match="xdot must have the shape of x"):
        seds.fit_seds(jax.random.key(0), x, x[:, :1], 2)
    with pytest.raises(ValueError, match=r"x must have shape \(N, d\)"):
        seds.fit_seds(jax.random.key(0), x[None], x[None], 2)
    bad = x.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="x contains NaN"):
        seds.fit_seds(jax.random.key(0), bad, x, 2)
    with pytest.raises(ValueError, match="unknown objective 'l1'"):
        seds.fit_seds(jax.random.key(0), x, x, 2, objective="l1")
    with pytest.raises(ValueError, match="eps must be positive"):
        seds.fit_seds(jax.random.key(0), x, x, 2, eps=0.0)
    with pytest.raises(ValueError, match="one key per data set"):
        seds.fit_seds_batch(jax.random.split(jax.random.key(0), 3), x[None], x[None], 2)


@pytest.fixture(scope="module")
def lasa():
    """Train (demos 0-3) and test (demos 4-6) splits of a few shapes, subsampled."""
    train = [D.load_lasa(n, range(4), subsample=20) for n in SHAPES]
    test = [D.load_lasa(n, range(4, 7), subsample=5) for n in SHAPES]
    return train, test


# Both objectives; between them both Lyapunov settings and both gating settings are covered.
LASA_CONFIGS = {
    "mse": dict(objective="mse", learn_lyapunov=True, fit_gating=False),
    "likelihood": dict(objective="likelihood", learn_lyapunov=False, fit_gating=True),
}


@pytest.fixture(scope="module", params=sorted(LASA_CONFIGS))
def lasa_fit(request, lasa):
    train, _ = lasa
    x = np.stack([t.flat()[0] for t in train])
    v = np.stack([t.flat()[1] for t in train])
    m = np.stack([t.flat()[2] for t in train])
    keys = jax.random.split(jax.random.key(0), len(SHAPES))
    models, info = seds.fit_seds_batch(keys, x, v, K_LASA, mask=m, eps=EPS_LASA, max_iter=300,
                                       **LASA_CONFIGS[request.param])
    return request.param, models, info


def _rollout_batch(model, starts, dt, n_steps):
    run = jax.jit(jax.vmap(lambda x0: ds.rollout(lambda x: seds.velocity(model, x), x0, dt=dt, n_steps=n_steps)))
    return np.asarray(run(jnp.asarray(starts, jnp.float32)))


def test_lasa_fits_are_stable_and_converge(lasa, lasa_fit):
    train, _ = lasa
    objective, models, info = lasa_fit
    assert np.all(np.asarray(info.loss) < np.asarray(info.init_loss))
    for i, name in enumerate(SHAPES):
        model = jax.tree.map(lambda a: a[i], models)
        report = stability.check_stability(model, key=jax.random.key(i))
        print(f"{objective} {name}: {report}")
        assert report.stable
        assert report.max_sym_eig.max() <= -EPS_LASA * (1 - 1e-4)
        x = train[i].flat()[0][train[i].flat()[2]]
        centre, half = 0.5 * (x.min(0) + x.max(0)), 0.75 * (x.max(0) - x.min(0))
        starts = np.asarray(jax.random.uniform(jax.random.key(7), (100, 2), minval=centre - half,
                                               maxval=centre + half))
        # dV/dt <= -2 eps |x|^2 for V = x'Px, so |x(t)| <= sqrt(cond P) |x0| exp(-eps t / lambda_max(P)):
        # run until that bound is 1 mm and check the rollouts got there.
        lam = np.linalg.eigvalsh(np.asarray(model.lyapunov))
        r0 = np.linalg.norm(starts, axis=-1).max()
        t_end = lam[-1] / EPS_LASA * np.log(np.sqrt(lam[-1] / lam[0]) * r0 / 1.0)
        traj = _rollout_batch(model, starts, 0.02, int(np.ceil(t_end / 0.02)))
        final = np.linalg.norm(traj[:, -1], axis=-1)
        assert final.max() < 1.0, f"{name}: farthest end point {final.max():.3f} mm from the target after {t_end:.0f} s"


def test_lasa_fits_reproduce_held_out_demos(lasa, lasa_fit):
    _, test = lasa
    objective, models, _ = lasa_fit
    dtw = jax.jit(jax.vmap(ds_metrics.dtw_distance))
    for i, name in enumerate(SHAPES):
        model = jax.tree.map(lambda a: a[i], models)
        x, v, m = (jnp.asarray(a) for a in test[i].flat())
        pred = jax.vmap(lambda xi: seds.velocity(model, xi))(x.astype(jnp.float32))
        rmse = float(ds_metrics.velocity_rmse(pred, v, m))
        e_dot = float(ds_metrics.seds_velocity_error(pred, v, m))
        speed = float(jnp.sqrt(jnp.sum(jnp.where(m[:, None], v * v, 0)) / jnp.sum(m)))
        t_len = test[i].x.shape[1]
        dt = float(test[i].times[0, 1])
        starts = test[i].x[:, 0]
        traj = _rollout_batch(model, starts, dt, t_len - 1)  # same duration as the demo
        dist = np.asarray(dtw(jnp.asarray(traj), jnp.asarray(test[i].x, jnp.float32),
                              jnp.asarray(test[i].mask), jnp.asarray(test[i].mask)))
        dtw_per_point = dist.mean() / t_len
        print(f"{objective} {name}: test RMSE {rmse:.2f} mm/s (rms speed {speed:.1f}), e_dot {e_dot:.3f}, "
              f"DTW {dist.mean():.0f} mm ({dtw_per_point:.2f} mm per sample)")
        # Loose: much better than standing still, the right direction, paths close to the demos.
        assert rmse < 0.7 * speed
        assert e_dot < 0.8  # standing still scores about 1, reversing about 2
        assert dtw_per_point < 10.0


def test_check_stability_ignores_samples_at_the_equilibrium():
    # Demo end points sit exactly at the target; x.f(x) = 0 there is no counterexample.
    model = seds.constrain(_random_params(jax.random.key(7), 3, 2), 0.05)
    samples = jnp.concatenate([jnp.zeros((4, 2)), jax.random.normal(jax.random.key(8), (50, 2))])
    report = stability.check_stability(model, samples=samples)
    assert report.stable and report.n_samples == 50, str(report)


def _bent_demos(n=8, steps=60, seed=0):
    """Env-style demos (pose, velocity, length, target) of S-bent 3-D paths into a goal from
    either side of it (two bundles: restarts of a K=3 fit end in different optima)."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 3.0, steps)[:, None]
    pose, vel = [], []
    for i in range(n):
        side = 1 if i % 2 else -1
        x0 = rng.uniform([0.1, -0.3, 0.05], [0.2, -0.2, 0.1]) * np.array([side, 1, 1])
        p = x0 * np.exp(-1.5 * t) + 0.08 * np.sin(3.0 * t) * np.exp(-t) * np.array([0.0, side, -1.0])
        pose.append(p)
        vel.append(np.gradient(p, t[:, 0], axis=0))
    target = rng.uniform(-0.01, 0.01, (n, 3))
    pose = np.asarray(pose) + target[:, None, :]
    return {"pose": pose, "velocity": np.asarray(vel), "length": np.full(n, steps), "target": target}


def test_fit_skill_keeps_the_lowest_loss_of_its_restarts():
    from sacgmm_jax.refine import skill_fit

    demos = _bent_demos()
    key = jax.random.key(4)
    cfg = skill_fit.SkillConfig(n_components=3, max_iter=60, fit_restarts=3)
    one = skill_fit.SkillConfig(n_components=3, max_iter=60, fit_restarts=1)
    _, kept = skill_fit.fit_skill(key, demos, cfg)
    keys = [key, jax.random.fold_in(key, 1), jax.random.fold_in(key, 2)]
    singles = [float(skill_fit.fit_skill(k, demos, one)[1].loss) for k in keys]
    assert min(singles) < singles[0] - 1e-5, singles   # a later restart wins on these demos
    assert float(kept.loss) == pytest.approx(min(singles), rel=1e-5), (float(kept.loss), singles)
    with pytest.raises(ValueError, match="fit_restarts must be an integer >= 1, got 0"):
        skill_fit.fit_skill(key, demos, skill_fit.SkillConfig(fit_restarts=0))
