"""Stable Estimator of Dynamical Systems (Khansari-Zadeh & Billard, 2011).

In target-relative coordinates (target at the origin) SEDS is the velocity field

    f(x) = sum_k h_k(x) A_k x,   h_k(x) = pi_k N(x | mu_k, Sigma_k) / sum_j pi_j N(x | mu_j, Sigma_j).

Global asymptotic stability (V(x) = |x|^2 decreases everywhere) holds when every A_k has a
negative definite symmetric part. Here it holds *by parametrisation* for any raw parameter
value: A_k = -(B_k B_k^T + eps I) + (W_k - W_k^T), so sym(A_k) <= -eps I exactly, and the
mixture's velocity means are tied to mu_xdot_k = A_k mu_k (no offsets). Fitting is an
unconstrained L-BFGS problem on the raw parameters, from an EM initialisation.

With `learn_lyapunov=True` the Lyapunov function is V(x) = x^T P x with a learned SPD P
(trace d), as in LPV-DS: A_k = P^-1 S_k with S_k as above, so P A_k + A_k^T P = 2 sym(S_k)
<= -2 eps I. It can follow motions that move away from the target for a while (x . f(x) > 0),
which V = |x|^2 forbids. P = I gives classic SEDS.

With `fit_gating=False` the priors, means and covariances stay at the EM fit and only the
dynamics (B_k, W_k, P, Sigma_eps_k) are optimised: fewer free parameters, and on LASA it
generalises better to held-out demonstrations than optimising everything (bench/lasa_accuracy.py).

The same model is a GMM over the joint (x, xdot) space (`to_gmm`): with
Sigma_xdotx = A Sigma_x and Sigma_xdot = A Sigma_x A^T + Sigma_eps, Gaussian mixture
regression of xdot on x reproduces f exactly.

Units: `SedsModel` and every public argument are in the data's units; fitting works on
data divided by scalar position / velocity scales (scalars keep sym(A) negative definite).
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import optax
import optax.tree_utils as otu
from flax import struct

from sacgmm_jax._compat import enable_x64, full_float32
from sacgmm_jax.skill.em import fit_em_jit
from sacgmm_jax.skill.gmm import Gmm, log_pdf, log_responsibilities, responsibilities

OBJECTIVES = ("mse", "likelihood")
_MIN_STD = 1e-3      # floor on every std (normalised units): the likelihood cannot collapse a component
_INIT_MARGIN = 1e-2  # init pushes sym(A_k) this far past -eps, so B_k starts away from the B = 0 saddle
_LYAP_FLOOR = 0.02   # smallest eigenvalue of P / trace(P), before the floor is added
_LINESEARCH_STEPS = 30
_LBFGS_MEMORY = 10


@struct.dataclass
class SedsParams:
    """Unconstrained parameters; every value is a stable SEDS model (see `constrain`).

    logits:    (K,)      priors = softmax(logits)
    means:     (K, d)    mu_k of the position marginal
    chol_raw:  (K, d, d) strict lower triangle = Cholesky of Sigma_k, diagonal through softplus
    b:         (K, d, d) A_k = -(b b^T + eps I) + (w - w^T)
    w:         (K, d, d)
    noise_raw: (K, d, d) like chol_raw, Cholesky of Sigma_eps_k (the xdot | x, k covariance)
    lyap_raw:  (d, d)    like chol_raw, Cholesky of P up to scale (read only with learn_lyapunov)
    """

    logits: jax.Array
    means: jax.Array
    chol_raw: jax.Array
    b: jax.Array
    w: jax.Array
    noise_raw: jax.Array
    lyap_raw: jax.Array


@struct.dataclass
class SedsModel:
    """A SEDS velocity field in target-relative coordinates.

    log_priors: (K,) normalised log mixing weights
    means:      (K, d) position means mu_k
    chol:       (K, d, d) lower Cholesky factors of the position covariances Sigma_k
    a:          (K, d, d) linear maps with P a_k + a_k^T P negative definite
    noise_chol: (K, d, d) lower Cholesky factors of Sigma_eps_k (used only by `to_gmm`)
    lyapunov:   (d, d) P of the Lyapunov function V(x) = x^T P x (identity for classic SEDS)
    """

    log_priors: jax.Array
    means: jax.Array
    chol: jax.Array
    a: jax.Array
    noise_chol: jax.Array
    lyapunov: jax.Array

    @property
    def n_components(self) -> int:
        return self.means.shape[-2]

    @property
    def dim(self) -> int:
        return self.means.shape[-1]


@struct.dataclass
class SedsInfo:
    """Diagnostics of one fit (batched like the fit under `vmap`).

    loss / init_loss: () objective (normalised units) after and before L-BFGS
    n_iter:           () L-BFGS iterations
    grad_norm:        () gradient norm at the returned parameters
    converged:        () bool, stopped on tol / gtol before max_iter
    eps:              () contraction margin in data units: eig(sym(A_k)) <= -eps
    em_log_likelihood: () of the EM initialisation (normalised joint data)
    """

    loss: jax.Array
    init_loss: jax.Array
    n_iter: jax.Array
    grad_norm: jax.Array
    converged: jax.Array
    eps: jax.Array
    em_log_likelihood: jax.Array


def _chol_from_raw(raw: jax.Array) -> jax.Array:
    """(..., d, d) raw -> lower-triangular with diagonal softplus(raw_ii) + _MIN_STD."""
    diag = jax.nn.softplus(jnp.diagonal(raw, axis1=-2, axis2=-1)) + _MIN_STD
    return jnp.tril(raw, -1) + diag[..., None] * jnp.eye(raw.shape[-1], dtype=raw.dtype)


def _raw_from_chol(chol: jax.Array) -> jax.Array:
    """Inverse of `_chol_from_raw` (diagonals at or below _MIN_STD are mapped just above it)."""
    y = jnp.maximum(jnp.diagonal(chol, axis1=-2, axis2=-1) - _MIN_STD, 1e-6)
    raw_diag = y + jnp.log(-jnp.expm1(-y))  # inverse softplus, stable for small and large y
    return jnp.tril(chol, -1) + raw_diag[..., None] * jnp.eye(chol.shape[-1], dtype=chol.dtype)


@full_float32
def stable_matrices(b: jax.Array, w: jax.Array, eps) -> jax.Array:
    """A = -(b b^T + eps I) + (w - w^T). b, w (..., d, d) -> (..., d, d), sym(A) <= -eps I."""
    eye = jnp.eye(b.shape[-1], dtype=b.dtype)
    bt = jnp.swapaxes(b, -1, -2)
    return -(b @ bt + eps * eye) + (w - jnp.swapaxes(w, -1, -2))


@full_float32
def lyapunov_matrix(lyap_raw: jax.Array) -> jax.Array:
    """(d, d) raw -> SPD P with trace d (its scale is not identifiable) and condition number
    at most about d / _LYAP_FLOOR, so A_k = P^-1 S_k stays well conditioned in float32."""
    chol = _chol_from_raw(lyap_raw)
    d = lyap_raw.shape[-1]
    p = chol @ chol.T
    p = p / jnp.trace(p)
    return d * (p + _LYAP_FLOOR * jnp.eye(d, dtype=p.dtype)) / (1.0 + d * _LYAP_FLOOR)


@full_float32
def constrain(params: SedsParams, eps, learn_lyapunov: bool = False) -> SedsModel:
    """Raw parameters -> model, in the same units. eps: () contraction margin.

    learn_lyapunov (static): P from `lyap_raw` and A_k = P^-1 S_k; otherwise P = I.
    """
    s = stable_matrices(params.b, params.w, eps)
    d = s.shape[-1]
    if learn_lyapunov:
        p = lyapunov_matrix(params.lyap_raw)
        a = jnp.linalg.solve(jnp.broadcast_to(p, s.shape), s)
    else:
        p = jnp.eye(d, dtype=s.dtype)
        a = s
    return SedsModel(
        log_priors=jax.nn.log_softmax(params.logits),
        means=params.means,
        chol=_chol_from_raw(params.chol_raw),
        a=a,
        noise_chol=_chol_from_raw(params.noise_raw),
        lyapunov=p,
    )


def marginal(model: SedsModel) -> Gmm:
    """The position marginal p(x) as a `Gmm` over R^d (it gives the weights h_k)."""
    return Gmm(log_priors=model.log_priors, means=model.means, chol=model.chol)


@full_float32
def velocity(model: SedsModel, x: jax.Array) -> jax.Array:
    """f(x) = sum_k h_k(x) A_k x. x (d,) -> (d,). h_k in log space, so finite far away."""
    h = jnp.exp(log_responsibilities(marginal(model), x))
    return jnp.einsum("k,kij,j->i", h, model.a, x)


@full_float32
def to_gmm(model: SedsModel) -> Gmm:
    """The joint GMM over (x, xdot) (2d dims) whose GMR xdot | x equals `velocity`.

    Component k: mean (mu_k, A_k mu_k), Cholesky [[L_k, 0], [A_k L_k, L_eps_k]], i.e.
    Sigma_xdotx = A_k Sigma_k, Sigma_xdot = A_k Sigma_k A_k^T + Sigma_eps_k.
    """
    k, d = model.means.shape
    a_l = model.a @ model.chol
    top = jnp.concatenate([model.chol, jnp.zeros((k, d, d), model.chol.dtype)], axis=-1)
    bottom = jnp.concatenate([a_l, model.noise_chol], axis=-1)
    return Gmm(
        log_priors=model.log_priors,
        means=jnp.concatenate([model.means, jnp.einsum("kij,kj->ki", model.a, model.means)], axis=-1),
        chol=jnp.concatenate([top, bottom], axis=-2),
    )


def rescale(model: SedsModel, pos_scale, vel_scale) -> SedsModel:
    """The same field after x -> pos_scale x, xdot -> vel_scale xdot (positive scalars)."""
    return SedsModel(
        log_priors=model.log_priors,
        means=pos_scale * model.means,
        chol=pos_scale * model.chol,
        a=(vel_scale / pos_scale) * model.a,
        noise_chol=vel_scale * model.noise_chol,
        lyapunov=model.lyapunov,
    )


def objective_value(model: SedsModel, x, xdot, mask, objective: str) -> jax.Array:
    """Masked mean over points x, xdot (N, d), mask (N,) -> ().

    "mse": |f(x) - xdot|^2. "likelihood": -log p(x, xdot) under `to_gmm(model)`.
    """
    w = mask.astype(x.dtype)
    if objective == "mse":
        err = jax.vmap(lambda xi: velocity(model, xi))(x) - xdot
        per_point = jnp.sum(err * err, axis=-1)
    elif objective == "likelihood":
        joint = to_gmm(model)
        per_point = -jax.vmap(lambda z: log_pdf(joint, z))(jnp.concatenate([x, xdot], axis=-1))
    else:
        raise ValueError(f"unknown objective {objective!r}; choose one of {OBJECTIVES}")
    return jnp.sum(jnp.where(mask, per_point, 0.0)) / jnp.sum(w)


@full_float32
def init_params(joint: Gmm, x, xdot, mask, eps, reg) -> SedsParams:
    """Raw parameters from an EM fit `joint` over (x, xdot) (2d dims) of the same data.

    Priors, means and covariances come from the position marginal of `joint`; A_k is the
    least-squares fit xdot ~ A_k x weighted by the joint responsibilities (no offset, as SEDS
    requires), projected into the stable set by clipping eig(sym(A_k)) to <= -eps - margin.
    Sigma_eps_k is the weighted residual covariance. x, xdot (N, d), mask (N,).
    """
    d = x.shape[-1]
    eye = jnp.eye(d, dtype=x.dtype)
    r = jax.vmap(lambda z: responsibilities(joint, z))(jnp.concatenate([x, xdot], axis=-1))
    r = r * mask[:, None].astype(x.dtype)  # (N, K)
    sxx = jnp.einsum("nk,ni,nj->kij", r, x, x) + reg * eye
    svx = jnp.einsum("nk,ni,nj->kij", r, xdot, x)
    a_ls = jnp.swapaxes(jnp.linalg.solve(sxx, jnp.swapaxes(svx, -1, -2)), -1, -2)  # svx sxx^-1
    sym = 0.5 * (a_ls + jnp.swapaxes(a_ls, -1, -2))
    lam, vec = jnp.linalg.eigh(sym)
    # b b^T = -sym_clipped - eps I, with every eigenvalue of it >= the margin.
    b = vec * jnp.sqrt(jnp.maximum(-lam - eps, _INIT_MARGIN))[..., None, :]
    w = 0.25 * (a_ls - jnp.swapaxes(a_ls, -1, -2))  # w - w^T = skew part of a_ls
    a0 = stable_matrices(b, w, eps)
    res = xdot[None] - jnp.einsum("kij,nj->kni", a0, x)  # (K, N, d)
    mass = jnp.maximum(r.sum(0), jnp.finfo(x.dtype).tiny)
    noise = jnp.einsum("nk,kni,knj->kij", r, res, res) / mass[:, None, None] + reg * eye
    return SedsParams(
        logits=joint.log_priors,
        means=joint.means[:, :d],
        chol_raw=_raw_from_chol(joint.chol[:, :d, :d]),  # leading block of the joint Cholesky
        b=b,
        w=w,
        noise_raw=_raw_from_chol(jnp.linalg.cholesky(noise)),
        lyap_raw=_raw_from_chol(eye),
    )


def _tree_norm(tree) -> jax.Array:
    return jnp.sqrt(sum(jnp.sum(leaf * leaf) for leaf in jax.tree.leaves(tree)))


def lbfgs_minimise(loss_fn, params0, *, max_iter: int, tol, gtol):
    """Minimise loss_fn(params) -> () with optax L-BFGS + zoom line search in a while loop.

    Stops at max_iter, when the relative decrease (f_old - f_new) / max(|f_old|, |f_new|, 1)
    falls to tol or below, when the gradient norm falls to gtol or below, or when a step
    would not decrease the loss (the previous parameters are kept). Returns
    (params, (loss, init_loss, n_iter, grad_norm, converged)).
    """
    opt = optax.lbfgs(
        memory_size=_LBFGS_MEMORY,
        linesearch=optax.scale_by_zoom_linesearch(max_linesearch_steps=_LINESEARCH_STEPS),
    )
    value_and_grad = optax.value_and_grad_from_state(loss_fn)
    f0, g0 = jax.value_and_grad(loss_fn)(params0)
    dtype = f0.dtype
    inf = jnp.asarray(jnp.inf, dtype)

    def cond(carry):
        _, _, it, f, rel, gnorm = carry
        return (it < max_iter) & (rel > tol) & (gnorm > gtol) & jnp.isfinite(f)

    def body(carry):
        params, state, it, _, _, gnorm = carry
        value, grad = value_and_grad(params, state=state)
        updates, new_state = opt.update(grad, state, params, value=value, grad=grad, value_fn=loss_fn)
        new_params = optax.apply_updates(params, updates)
        new_value = otu.tree_get(new_state, "value")
        new_gnorm = _tree_norm(otu.tree_get(new_state, "grad"))
        improved = jnp.isfinite(new_value) & (new_value <= value)
        rel = (value - new_value) / jnp.maximum(jnp.maximum(jnp.abs(value), jnp.abs(new_value)), 1.0)

        def keep(new, old):
            return jax.tree.map(lambda n, o: jnp.where(improved, n, o), new, old)

        return (
            keep(new_params, params),
            keep(new_state, state),
            it + 1,
            jnp.where(improved, new_value, value),
            jnp.where(improved, rel, -inf),
            jnp.where(improved, new_gnorm, gnorm),
        )

    init = (params0, opt.init(params0), jnp.asarray(0), f0, inf, _tree_norm(g0))
    params, _, it, f, rel, gnorm = jax.lax.while_loop(cond, body, init)
    converged = (rel <= tol) | (gnorm <= gtol)
    return params, (f, f0, it, gnorm, converged)


def _scales(x, xdot, mask):
    """Root-mean-square position and velocity per dimension over masked-in points."""
    w = mask.astype(x.dtype)[:, None]
    n = jnp.sum(w) * x.shape[-1]
    tiny = jnp.finfo(x.dtype).tiny
    return (jnp.sqrt(jnp.sum(w * x * x) / n) + tiny, jnp.sqrt(jnp.sum(w * xdot * xdot) / n) + tiny)


@functools.partial(
    jax.jit,
    static_argnames=(
        "n_components", "objective", "learn_lyapunov", "fit_gating", "max_iter", "em_restarts", "em_max_iter"
    ),
)
@full_float32
def fit_seds_jit(
    key: jax.Array,
    x: jax.Array,
    xdot: jax.Array,
    mask: jax.Array,
    n_components: int,
    *,
    objective: str = "mse",
    learn_lyapunov: bool = False,
    fit_gating: bool = True,
    eps=1e-2,
    max_iter: int = 300,
    tol=1e-9,
    gtol=1e-7,
    em_restarts: int = 3,
    em_max_iter: int = 100,
    reg=1e-4,
) -> tuple[SedsModel, SedsInfo]:
    """Pure SEDS fit (no validation): EM on (x, xdot), then L-BFGS on the raw parameters.

    x, xdot (N, d), mask (N,) bool (False = padding). eps: contraction margin in data units
    (1 / time). reg: covariance regularisation in normalised units. `vmap` over
    key / x / xdot / mask (and eps) fits many data sets at once. Returns the model in data
    units and a `SedsInfo`.
    """
    sx, sv = _scales(x, xdot, mask)
    xn, vn = x / sx, xdot / sv
    eps_n = eps * sx / sv
    weights = mask.astype(x.dtype)
    joint, em_info = fit_em_jit(
        key, jnp.concatenate([xn, vn], axis=-1), weights, n_components, em_restarts, em_max_iter, 1e-6, reg
    )
    params0 = init_params(joint, xn, vn, mask, eps_n, reg)

    def frozen(params):
        if fit_gating:
            return params
        # Priors, means and covariances stay at the EM fit (and get zero gradient).
        return params.replace(logits=params0.logits, means=params0.means, chol_raw=params0.chol_raw)

    def loss_fn(params):
        return objective_value(constrain(frozen(params), eps_n, learn_lyapunov), xn, vn, mask, objective)

    params, (f, f0, it, gnorm, conv) = lbfgs_minimise(loss_fn, params0, max_iter=max_iter, tol=tol, gtol=gtol)
    model = rescale(constrain(frozen(params), eps_n, learn_lyapunov), sx, sv)
    info = SedsInfo(
        loss=f, init_loss=f0, n_iter=it, grad_norm=gnorm, converged=conv,
        eps=jnp.asarray(eps, x.dtype), em_log_likelihood=em_info.log_likelihood,
    )
    return model, info


def _check_fit_args(x, xdot, mask, n_components, objective, eps, max_iter, tol, batched: bool):
    lead = "(B, N, d)" if batched else "(N, d)"
    want = 3 if batched else 2
    x = np.asarray(x, dtype=np.float64)
    xdot = np.asarray(xdot, dtype=np.float64)
    if x.ndim != want:
        raise ValueError(f"x must have shape {lead}, got shape {x.shape}")
    if xdot.shape != x.shape:
        raise ValueError(f"xdot must have the shape of x {x.shape}, got {xdot.shape}")
    mask = np.ones(x.shape[:-1], dtype=bool) if mask is None else np.asarray(mask)
    if mask.shape != x.shape[:-1]:
        raise ValueError(f"mask must have shape {x.shape[:-1]} to match x {x.shape}, got {mask.shape}")
    mask = mask.astype(bool)
    for name, a in (("x", x), ("xdot", xdot)):
        if not np.all(np.isfinite(a[mask])):
            raise ValueError(f"{name} contains NaN or inf at unmasked points")
    if objective not in OBJECTIVES:
        raise ValueError(f"unknown objective {objective!r}; choose one of {OBJECTIVES}")
    if not isinstance(n_components, (int, np.integer)) or n_components < 1:
        raise ValueError(f"n_components must be an integer >= 1, got {n_components!r}")
    n_points = int(np.min(mask.sum(axis=-1)))
    if n_components > n_points:
        raise ValueError(f"n_components={n_components} is larger than the number of points ({n_points})")
    if not (np.all(np.isfinite(eps)) and np.all(np.asarray(eps) > 0)):
        raise ValueError(f"eps must be positive and finite, got {eps!r}")
    if not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
        raise ValueError(f"max_iter must be an integer >= 1, got {max_iter!r}")
    if not (np.isfinite(tol) and tol >= 0):
        raise ValueError(f"tol must be finite and >= 0, got {tol!r}")
    # Padding is zeroed so that no NaN in it can reach a gradient through a masked product.
    x = np.where(mask[..., None], x, 0.0)
    xdot = np.where(mask[..., None], xdot, 0.0)
    return x, xdot, mask


def _fit_host(fit, key, x, xdot, mask, **kwargs):
    """Run `fit` in float64 and hand back float arrays of the caller's default dtype."""
    dtype = jnp.asarray(0.0).dtype
    with enable_x64(True):
        model, info = fit(key, jnp.asarray(x), jnp.asarray(xdot), jnp.asarray(mask), **kwargs)
        model, info = jax.tree.map(np.asarray, (model, info))

    def cast(a):
        return jnp.asarray(a, dtype) if np.issubdtype(a.dtype, np.floating) else jnp.asarray(a)

    return jax.tree.map(cast, model), jax.tree.map(cast, info)


def fit_seds(
    key, x, xdot, n_components, *, mask=None, objective="mse", learn_lyapunov=False, fit_gating=True, eps=1e-2,
    max_iter=300, tol=1e-9, gtol=1e-7, em_restarts=3, em_max_iter=100, reg=1e-4,
) -> tuple[SedsModel, SedsInfo]:
    """Fit SEDS to target-relative data x, xdot (N, d) (mask (N,) marks real points).

    objective: "mse" (velocity error) or "likelihood" (joint negative log-likelihood).
    learn_lyapunov: also learn P of V(x) = x^T P x (see the module docstring).
    fit_gating: also optimise priors, means and covariances (classic SEDS); False keeps the
    EM gating and fits only the dynamics (A_k, P, Sigma_eps), which generalises better
    between demonstrations.
    eps: contraction margin in data units (1 / time): every eig(sym(P A_k)) <= -eps. A tiny
    eps is still stable but may converge slowly far from the data.
    max_iter / tol / gtol: L-BFGS cap, relative loss decrease and gradient norm to stop at.
    em_restarts / em_max_iter: of the EM initialisation. reg: covariance regularisation
    (data normalised to unit rms per axis).
    Fitting runs in float64; the result uses the default float dtype. Raises ValueError on
    bad shapes, NaN, unknown objective, K < 1 or K larger than the number of points.
    """
    x, xdot, mask = _check_fit_args(x, xdot, mask, n_components, objective, eps, max_iter, tol, batched=False)
    return _fit_host(
        fit_seds_jit, key, x, xdot, mask, eps=eps, tol=tol, gtol=gtol, reg=reg,
        **_static_options(n_components, objective, learn_lyapunov, fit_gating, max_iter, em_restarts, em_max_iter),
    )


def fit_seds_batch(
    keys, x, xdot, n_components, *, mask=None, objective="mse", learn_lyapunov=False, fit_gating=True, eps=1e-2,
    max_iter=300, tol=1e-9, gtol=1e-7, em_restarts=3, em_max_iter=100, reg=1e-4,
) -> tuple[SedsModel, SedsInfo]:
    """`fit_seds` for B data sets in one vmapped call: keys (B,), x, xdot (B, N, d), mask (B, N).

    eps may be a scalar or (B,). Returns a batched SedsModel / SedsInfo (leading axis B).
    """
    x, xdot, mask = _check_fit_args(x, xdot, mask, n_components, objective, eps, max_iter, tol, batched=True)
    b = x.shape[0]
    if np.shape(keys)[:1] != (b,):
        raise ValueError(f"need one key per data set: {b} data sets, keys of shape {np.shape(keys)}")
    eps_b = np.broadcast_to(np.asarray(eps, np.float64), (b,))
    fit = functools.partial(
        fit_seds_jit, tol=tol, gtol=gtol, reg=reg,
        **_static_options(n_components, objective, learn_lyapunov, fit_gating, max_iter, em_restarts, em_max_iter),
    )

    def batched(keys, x, xdot, mask):
        return jax.vmap(lambda k, xi, vi, mi, ei: fit(k, xi, vi, mi, eps=ei))(keys, x, xdot, mask, jnp.asarray(eps_b))

    return _fit_host(batched, keys, x, xdot, mask)


def _static_options(n_components, objective, learn_lyapunov, fit_gating, max_iter, em_restarts, em_max_iter):
    return dict(
        n_components=int(n_components), objective=objective, learn_lyapunov=bool(learn_lyapunov),
        fit_gating=bool(fit_gating), max_iter=int(max_iter), em_restarts=int(em_restarts),
        em_max_iter=int(em_max_iter),
    )
