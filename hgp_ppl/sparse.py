"""Sparse GP nodes: M inducing inputs ``Z`` stand in for a node's N training latents.

A full GP node costs O(N³) to train and O(N) per prediction; with inducing
inputs both drop to O(N M²) and O(M).  The three classic approximations share
one form (Quiñonero-Candela & Rasmussen, 2005): with ``Q = K_NM K_MM⁻¹ K_MN``,
each output column is Gaussian ``N(0, Q + Λ)``,

- ``vfe`` (the default): DTC's likelihood minus ``D / (2 β⁻¹) · tr(K − Q)``,
  Titsias' (2009) variational lower bound on the full GP's likelihood;
- ``fitc``: ``Λ = β⁻¹ I + diag(K − Q)``, the fully independent training
  conditional (Snelson & Ghahramani, 2006);
- ``dtc``: ``Λ = β⁻¹ I``, the deterministic training conditional.

Why VFE is the default: it is a lower bound on the full GP's log likelihood,
so the inducing inputs are variational parameters — moving them, or adding
more, can only bring the objective closer to the full model's, never past it
— while FITC and DTC are different models whose inducing inputs can be fitted
to the data like any hyperparameter.  It also measured best: on §5.1 with
M = 40 (half the 80 frames) VFE recovered the test poses as well as full GPs,
and FITC and DTC 2–4 mm worse (``docs/sparse-gp.md``, from
``benchmarks/sparse_nodes.py``).  The worry with VFE for a GP-LVM is its trace
term, divided by the node's noise (fixed at 1e-3 for inner nodes), which
pulls MAP latents towards the inducing inputs; at these sizes it did not
hurt.

The predictive of all three is the same expression in ``Λ``: with
``Σ = (K_MM + K_MN Λ⁻¹ K_NM)⁻¹``, the mean is ``k*ᵀ Σ K_MN Λ⁻¹ Y`` and the
variance ``k** − k*ᵀ (K_MM⁻¹ − Σ) k*``.  :func:`sparse_posterior` writes it in
the fields of a full node's :class:`~hgp_ppl.gp.Posterior`: ``X`` holds ``Z``,
``alpha`` the M weights and ``L_inv`` a factor ``F`` with ``FᵀF = K_MM⁻¹ − Σ``, so
every prediction, sampler and batch layout works on sparse and full nodes
alike.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np

from .gp import JITTER, LOG_2PI, Posterior, noise_variance
from .kernels import RBFBiasParams, rbf_bias, rbf_bias_diag

#: The sparse likelihoods :func:`sparse_log_likelihood` knows.
APPROXIMATIONS = ("vfe", "fitc", "dtc")


def _check(approximation: str) -> None:
    if approximation not in APPROXIMATIONS:
        raise ValueError(f"unknown sparse approximation {approximation!r}; expected one of "
                         f"{', '.join(APPROXIMATIONS)}")


def _woodbury(params: RBFBiasParams, Z, X, Y, approximation: str):
    """What the likelihood and the posterior share: ``Lm`` (chol K_MM), the
    diagonal Λ (N,), ``LB`` (chol of B = I + A Λ⁻¹ Aᵀ with A = Lm⁻¹ K_MN),
    ``c = LB⁻¹ A Λ⁻¹ Y`` (M, D), ``Λ^-½ Y`` and tr(K − Q)."""
    m = Z.shape[0]
    Kmm = rbf_bias(params, Z, Z) + JITTER * jnp.eye(m, dtype=Z.dtype)
    Lm = jnp.linalg.cholesky(Kmm)
    A = jsl.solve_triangular(Lm, rbf_bias(params, Z, X), lower=True)
    gap = jnp.maximum(rbf_bias_diag(params, X) - jnp.sum(A**2, 0), 0.0)  # diag(K − Q) ≥ 0
    noise = noise_variance(params) + JITTER
    lam = noise + gap if approximation == "fitc" else jnp.full(X.shape[:1], noise)
    s = jnp.sqrt(lam)
    As, Ys = A / s, Y / s[:, None]
    LB = jnp.linalg.cholesky(jnp.eye(m, dtype=Z.dtype) + As @ As.T)
    c = jsl.solve_triangular(LB, As @ Ys, lower=True)
    return Lm, lam, LB, c, Ys, jnp.sum(gap)


def sparse_log_likelihood(params: RBFBiasParams, Z, X, Y, approximation: str = "vfe"):
    """``Σ_d log N(Y[:, d] | 0, Q + Λ)`` for inputs ``X`` (N, q), outputs ``Y``
    (N, D) and inducing inputs ``Z`` (M, q); with ``vfe``, less the trace term.
    O(N M² + N M D) through the Woodbury identity."""
    _check(approximation)
    n, d = Y.shape
    _, lam, LB, c, Ys, trace = _woodbury(params, Z, X, Y, approximation)
    out = (-0.5 * n * d * LOG_2PI - 0.5 * d * jnp.sum(jnp.log(lam)) - d * jnp.sum(jnp.log(jnp.diag(LB)))
           - 0.5 * jnp.sum(Ys**2) + 0.5 * jnp.sum(c**2))
    if approximation == "vfe":
        out = out - 0.5 * d * trace / (noise_variance(params) + JITTER)
    return out


def sparse_posterior(params: RBFBiasParams, Z, X, Y, mean=None, scale=1.0, approximation: str = "vfe") -> Posterior:
    """The predictive of a sparse node (module docstring) as a :class:`~hgp_ppl.gp.Posterior`
    over the inducing inputs: ``X`` is ``Z``."""
    _check(approximation)
    return _sparse_posterior(params, Z, X, Y, mean, scale, approximation)


@jax.jit
def _factor(Lm, LB):
    # K_MM⁻¹ − Σ = Lm⁻ᵀ (I − B⁻¹) Lm⁻¹, positive semi-definite; its symmetric
    # square root through an eigendecomposition, clipped at 0 against rounding.
    m = Lm.shape[0]
    eye = jnp.eye(m, dtype=Lm.dtype)
    LB_inv = jsl.solve_triangular(LB, eye, lower=True)
    inner = eye - LB_inv.T @ LB_inv
    Lm_inv = jsl.solve_triangular(Lm, eye, lower=True)
    C = Lm_inv.T @ inner @ Lm_inv
    w, V = jnp.linalg.eigh(0.5 * (C + C.T))
    return jnp.sqrt(jnp.maximum(w, 0.0))[:, None] * V.T


def _sparse_posterior(params, Z, X, Y, mean, scale, approximation) -> Posterior:
    Y = jnp.asarray(Y, X.dtype)
    mean = jnp.zeros(Y.shape[1], X.dtype) if mean is None else jnp.asarray(mean, X.dtype)
    scale = jnp.broadcast_to(jnp.asarray(scale, X.dtype), (Y.shape[1],))
    Lm, _, LB, c, _, _ = _woodbury(params, Z, X, Y, approximation)
    # α = Σ K_MN Λ⁻¹ Y = Lm⁻ᵀ LB⁻ᵀ c
    alpha = jsl.solve_triangular(Lm.T, jsl.solve_triangular(LB.T, c, lower=False), lower=False)
    return Posterior(params, Z, alpha, _factor(Lm, LB), mean, scale)


def initial_inducing(X, m: int):
    """``m`` rows of the initial latents ``X`` (N, q), evenly spaced over the
    rows: training frames are in time order, so they spread along every
    activity's path through the latent space."""
    idx = np.round(np.linspace(0, X.shape[0] - 1, m)).astype(int)
    return np.asarray(X)[idx].copy()
