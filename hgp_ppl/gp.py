"""One GP node: outputs ``Y`` (N, D) as D independent GPs over latent inputs ``X`` (N, q).

The kernel is RBF + bias + white (:mod:`hgp_ppl.kernels`).  Outputs are
centred by the caller (a node's mean is part of the model, not of the GP).
Cholesky factorisations add a small jitter on top of the white noise, so
duplicate or near-duplicate latent points never give a NaN.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl

from .kernels import RBFBiasParams, rbf_bias, rbf_bias_diag

JITTER = 1e-6
LOG_2PI = float(jnp.log(2.0 * jnp.pi))


def noise_variance(params: RBFBiasParams):
    """The white-noise variance β⁻¹ = exp(``log_noise``)."""
    return jnp.exp(params.log_noise)


def gram(params: RBFBiasParams, X):
    """K(X, X) + (β⁻¹ + jitter) I."""
    n = X.shape[0]
    return rbf_bias(params, X, X) + (noise_variance(params) + JITTER) * jnp.eye(n, dtype=X.dtype)


def log_marginal_likelihood(params: RBFBiasParams, X, Y):
    """log p(Y | X) = Σ_d log N(Y[:, d] | 0, K)."""
    n, d = Y.shape
    L = jnp.linalg.cholesky(gram(params, X))
    alpha = jsl.cho_solve((L, True), Y)
    return -0.5 * jnp.sum(Y * alpha) - d * jnp.sum(jnp.log(jnp.diag(L))) - 0.5 * n * d * LOG_2PI


class Posterior(NamedTuple):
    """What prediction needs, precomputed once after training (a PyTree).

    ``mean + scale ⊙ (k*ᵀ alpha)`` is the predictive mean; the predictive
    variance of output d is ``scale_d² · (k** − ‖L⁻¹ k*‖²)`` (plus
    ``scale_d² β⁻¹`` with the noise): the D outputs share one kernel.  The
    inverse Cholesky factor ``L⁻¹`` (not ``K⁻¹``) keeps that difference
    accurate in float32 when the noise is small.
    """

    params: RBFBiasParams
    X: jnp.ndarray  # (N, q) training inputs
    alpha: jnp.ndarray  # (N, D) K⁻¹ Y
    L_inv: jnp.ndarray  # (N, N) inverse of the Cholesky factor of K
    mean: jnp.ndarray  # (D,) output offset
    scale: jnp.ndarray  # (D,) output scale


def posterior(params: RBFBiasParams, X, Y, mean=None, scale=1.0) -> Posterior:
    """Posterior of a node trained on centred, scaled outputs ``Y``."""
    return _posterior(params, X, Y, mean, scale)


@jax.jit  # compiled (and kept by the persistent compilation cache): op by op it took seconds per model
def _posterior(params, X, Y, mean, scale) -> Posterior:
    Y = Y.astype(X.dtype)
    mean = jnp.zeros(Y.shape[1], X.dtype) if mean is None else jnp.asarray(mean, X.dtype)
    scale = jnp.broadcast_to(jnp.asarray(scale, X.dtype), (Y.shape[1],))
    K = gram(params, X)
    L = jnp.linalg.cholesky(K)
    alpha = jsl.cho_solve((L, True), Y)
    L_inv = jsl.solve_triangular(L, jnp.eye(X.shape[0], dtype=X.dtype), lower=True)
    return Posterior(params, X, alpha, L_inv, mean, scale)


def cross_kernel(params: RBFBiasParams, x, X):
    """k(x, X) (N,) for one point ``x`` (q,): the squared distance summed
    coordinate by coordinate (q is 2 or so), one fused loop with the
    exponential, where a matrix product over q would not fuse."""
    d2 = sum((x[i] - X[:, i]) ** 2 for i in range(X.shape[-1]))  # no reduction over a length-q axis
    return jnp.exp(params.log_variance - 0.5 * jnp.exp(params.log_inverse_width) * d2) + jnp.exp(params.log_bias)


def predict_mean(post: Posterior, x):
    """Predictive mean (D,) at one latent point ``x`` (q,)."""
    return post.mean + post.scale * (cross_kernel(post.params, x, post.X) @ post.alpha)


def predict(post: Posterior, x, *, include_noise: bool = True):
    """Predictive mean (D,) and per-output variance (D,) at one latent point ``x`` (q,)."""
    k = cross_kernel(post.params, x, post.X)  # (N,)
    mu = post.mean + post.scale * (k @ post.alpha)
    v = post.L_inv @ k
    var = rbf_bias_diag(post.params, x[None, :])[0] - v @ v
    if include_noise:
        var = var + noise_variance(post.params)
    return mu, jnp.maximum(var, JITTER) * post.scale**2


#: Where padded training inputs sit: far from every latent point, so their kernel value is 0.
PAD = 1e3


def pad_posterior(post: Posterior, n: int) -> Posterior:
    """``post`` with its training set padded to ``n`` points.

    Padded inputs sit at :data:`PAD` (kernel value 0) with zero weight, so the
    predictive is unchanged; padding lets posteriors of different sizes be
    stacked (one per activity) and indexed by a traced activity."""
    pad = n - post.X.shape[0]
    if pad < 0:
        raise ValueError(f"cannot pad a {post.X.shape[0]}-point posterior to {n} points")
    return post._replace(
        X=jnp.pad(post.X, ((0, pad), (0, 0)), constant_values=PAD),
        alpha=jnp.pad(post.alpha, ((0, pad), (0, 0))),
        L_inv=jnp.pad(post.L_inv, ((0, pad), (0, pad))),
    )


@jax.jit  # one compiled call rather than a pad and a stack per field, op by op
def stack_posteriors(posts) -> Posterior:
    """Posteriors of equal output size, padded to the largest and stacked: a
    leading axis on every field (index it with ``jax.tree.map(lambda v: v[a], ...)``)."""
    n = max(p.X.shape[0] for p in posts)
    return jax.tree.map(lambda *xs: jnp.stack(xs), *[pad_posterior(p, n) for p in posts])
