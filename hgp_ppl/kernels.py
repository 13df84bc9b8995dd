"""Covariance functions as pure JAX functions.

The kernels whose parameters training learns (:func:`rbf`, :func:`bias`,
:func:`rbf_bias` and :class:`RBFBiasParams`, white noise included) take each
positive parameter as its logarithm, so an unconstrained optimiser can move it
freely.  :func:`periodic_rbf`, only ever used with fixed values (the roots'
dynamics prior), takes plain ones: variance, lengthscale and period.

A kernel maps two sets of inputs ``(N, q)``, ``(M, q)`` to an ``(N, M)``
matrix; the white-noise term is added by the GP node (:mod:`hgp_ppl.gp`), not
here, so that predictive covariances can include or leave out the noise
explicitly.

- RBF: ``σ² exp(−γ/2 ‖x − x'‖²)`` (``γ`` is the inverse width, as in GPmat)
- bias: ``b`` (a constant offset shared by all inputs)
- periodic RBF (MacKay): ``σ² exp(−2 sin²(π (t − t') / p) / ℓ²)`` for scalar
  inputs ``t`` such as a cycle's phase
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp


class RBFBiasParams(NamedTuple):
    """Log-parameters of an RBF + bias kernel (plus the node's white noise)."""

    log_variance: jnp.ndarray  # σ²
    log_inverse_width: jnp.ndarray  # γ
    log_bias: jnp.ndarray  # b
    log_noise: jnp.ndarray  # white noise variance β⁻¹


def sq_dist(x1, x2):
    """Pairwise squared distances, clipped at 0 against round-off."""
    d = jnp.sum(x1**2, -1)[:, None] + jnp.sum(x2**2, -1)[None, :] - 2.0 * x1 @ x2.T
    return jnp.maximum(d, 0.0)


def rbf(x1, x2, log_variance, log_inverse_width):
    """The RBF kernel σ² exp(−γ/2 ‖x1 − x2‖²) between rows of ``x1`` (N, q) and ``x2`` (M, q): (N, M)."""
    return jnp.exp(log_variance) * jnp.exp(-0.5 * jnp.exp(log_inverse_width) * sq_dist(x1, x2))


def bias(x1, x2, log_bias):
    """The bias kernel: the constant b = exp(``log_bias``), (N, M) for ``x1`` (N, q), ``x2`` (M, q)."""
    return jnp.full((x1.shape[0], x2.shape[0]), jnp.exp(log_bias))


def rbf_bias(params: RBFBiasParams, x1, x2):
    """RBF + bias (no white noise)."""
    return rbf(x1, x2, params.log_variance, params.log_inverse_width) + bias(x1, x2, params.log_bias)


def rbf_bias_diag(params: RBFBiasParams, x):
    """Diagonal of :func:`rbf_bias` at ``x`` (N, q) -> (N,)."""
    return jnp.full(x.shape[:1], jnp.exp(params.log_variance) + jnp.exp(params.log_bias))


def periodic_rbf(t1, t2, *, variance=1.0, lengthscale=1.0, period=2.0 * jnp.pi):
    """Periodic RBF on scalar inputs ``t1`` (N,), ``t2`` (M,)."""
    d = t1[:, None] - t2[None, :]
    return variance * jnp.exp(-2.0 * jnp.sin(jnp.pi * d / period) ** 2 / lengthscale**2)
