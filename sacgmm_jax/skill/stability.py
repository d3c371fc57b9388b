"""Is a mixture-of-linear-systems velocity field globally stable at the origin?

Sufficient conditions (Khansari-Zadeh & Billard 2011; with P from LPV-DS), for
f(x) = sum_k h_k(x) (A_k x + b_k) and V(x) = x^T P x:
  * every b_k = 0 (the origin is an equilibrium), and
  * every sym(P A_k) = (P A_k + A_k^T P) / 2 is negative definite,
then dV/dt = 2 x^T P f(x) < 0 for all x != 0. `check_stability` reports both conditions and
the sampled sign of x^T P f(x), for a `SedsModel` (P its own, b_k = 0 by construction) or a
generic joint `Gmm` over (x, xdot) (P = I; A_k = Sigma_xdotx Sigma_x^-1, b_k = mu_xdot - A_k mu_x,
i.e. the per-component maps of GMR xdot | x). Host-side: returns numpy numbers.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from sacgmm_jax._compat import full_float32
from sacgmm_jax.skill import gmr, seds
from sacgmm_jax.skill.gmm import Gmm


@dataclasses.dataclass(frozen=True)
class StabilityReport:
    """max_sym_eig (K,): largest eigenvalue of sym(P A_k) per component.
    offsets (K,): |b_k| (0 for SEDS). offset_tol: |b_k| below it counts as 0.
    n_samples / n_decreasing: sampled points, and those with x^T P f(x) < 0.
    lyapunov (d, d): P. source: "seds" or "gmm".
    """

    max_sym_eig: np.ndarray
    offsets: np.ndarray
    offset_tol: float
    n_samples: int
    n_decreasing: int
    lyapunov: np.ndarray
    source: str

    @property
    def matrices_stable(self) -> bool:
        return bool(np.all(self.max_sym_eig < 0))

    @property
    def origin_is_equilibrium(self) -> bool:
        return bool(np.all(self.offsets <= self.offset_tol))

    @property
    def samples_decreasing(self) -> bool:
        return self.n_decreasing == self.n_samples

    @property
    def stable(self) -> bool:
        """The sufficient conditions hold (and no sample contradicts them)."""
        return self.matrices_stable and self.origin_is_equilibrium and self.samples_decreasing

    def __str__(self) -> str:
        identity = np.allclose(self.lyapunov, np.eye(self.lyapunov.shape[0]))
        sym = "sym(A_k)" if identity else "sym(P A_k)"
        dot = "x.f(x)<0" if identity else "x'P f(x)<0"
        worst = int(np.argmax(self.max_sym_eig))
        parts = []
        if self.matrices_stable:
            parts.append(f"all {sym} negative definite, max eig {self.max_sym_eig.max():.3g}")
        else:
            bad = int(np.sum(self.max_sym_eig >= 0))
            parts.append(
                f"{bad}/{len(self.max_sym_eig)} {sym} not negative definite "
                f"(component {worst}: max eig {self.max_sym_eig[worst]:+.3g})"
            )
        if self.source == "gmm":
            if self.origin_is_equilibrium:
                parts.append(f"offsets |b_k| <= {self.offsets.max():.2g} (origin is an equilibrium)")
            else:
                parts.append(
                    f"origin is not an equilibrium: max |b_k| = {self.offsets.max():.3g} > {self.offset_tol:.2g}"
                )
        parts.append(f"{dot} on {self.n_decreasing}/{self.n_samples} samples")
        return ("stable: " if self.stable else "NOT shown stable: ") + "; ".join(parts)


@full_float32
def linear_maps(model) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(A (K, d, d), b (K, d), P (d, d)) of a `SedsModel` or of a joint `Gmm` over (x, xdot)."""
    if isinstance(model, seds.SedsModel):
        return model.a, jnp.zeros(model.means.shape, model.a.dtype), model.lyapunov
    if isinstance(model, Gmm):
        if model.dim % 2:
            raise ValueError(f"a joint (x, xdot) Gmm needs an even dimension 2d, got {model.dim}")
        d = model.dim // 2
        cond = gmr.condition(model, tuple(range(d)), tuple(range(d, 2 * d)))
        a = cond.regression
        b = cond.out_mean - jnp.einsum("kij,kj->ki", a, cond.in_mean)
        return a, b, jnp.eye(d, dtype=a.dtype)
    raise ValueError(f"check_stability needs a SedsModel or a joint Gmm, got {type(model).__name__}")


def _velocity_fn(model):
    if isinstance(model, seds.SedsModel):
        return lambda x: seds.velocity(model, x)
    d = model.dim // 2
    cond = gmr.condition(model, tuple(range(d)), tuple(range(d, 2 * d)))
    return lambda x: gmr.predict(cond, x)


def sample_box(model) -> tuple[np.ndarray, np.ndarray]:
    """A box around the data a model was fitted to: 1.5x the box spanned by mu_k +- 2 std_k
    of the position marginal, and always containing the origin. -> (lo (d,), hi (d,))."""
    if isinstance(model, seds.SedsModel):
        means, cov = np.asarray(model.means), np.asarray(model.chol @ jnp.swapaxes(model.chol, -1, -2))
    else:
        d = model.dim // 2
        means, cov = np.asarray(model.means[:, :d]), np.asarray(model.covariances[:, :d, :d])
    std = np.sqrt(np.diagonal(cov, axis1=-2, axis2=-1))
    lo = np.minimum((means - 2 * std).min(0), 0.0)
    hi = np.maximum((means + 2 * std).max(0), 0.0)
    centre, half = 0.5 * (lo + hi), 0.75 * (hi - lo)
    return centre - half, centre + half


@full_float32
def check_stability(model, samples=None, key=None, *, n_samples: int = 1000, offset_tol: float = 1e-6):
    """Check the stability conditions of `model` (a SedsModel or a joint Gmm over (x, xdot)).

    samples: (N, d) points where the sign of x^T P f(x) is tested; otherwise `n_samples`
    points drawn with `key` uniformly in `sample_box(model)`. offset_tol: |b_k| at or below
    it counts as zero (absolute, in the data's velocity units).
    """
    a, b, p = linear_maps(model)
    d = a.shape[-1]
    if samples is None:
        if key is None:
            raise ValueError("check_stability needs either samples (N, d) or a PRNG key to draw them")
        lo, hi = sample_box(model)
        samples = jax.random.uniform(key, (n_samples, d), a.dtype, jnp.asarray(lo, a.dtype), jnp.asarray(hi, a.dtype))
    samples = jnp.asarray(samples, a.dtype)
    if samples.ndim != 2 or samples.shape[1] != d:
        raise ValueError(f"samples must have shape (N, {d}), got {samples.shape}")
    if not bool(jnp.all(jnp.isfinite(samples))):
        raise ValueError("samples contain NaN or inf")
    # The equilibrium itself has x.f(x) = 0; it is no counterexample (demo end points sit there).
    radius = jnp.linalg.norm(samples, axis=-1)
    samples = samples[np.asarray(radius > 1e-9 * jnp.maximum(1.0, jnp.max(radius)))]
    pa = p[None] @ a
    max_eig = jnp.linalg.eigvalsh(0.5 * (pa + jnp.swapaxes(pa, -1, -2)))[:, -1]
    f = jax.vmap(_velocity_fn(model))(samples)
    decreasing = jnp.einsum("ni,ij,nj->n", samples, p, f) < 0
    return StabilityReport(
        max_sym_eig=np.asarray(max_eig, np.float64),
        offsets=np.asarray(jnp.linalg.norm(b, axis=-1), np.float64),
        offset_tol=float(offset_tol),
        n_samples=int(samples.shape[0]),
        n_decreasing=int(jnp.sum(decreasing)),
        lyapunov=np.asarray(p, np.float64),
        source="seds" if isinstance(model, seds.SedsModel) else "gmm",
    )
