"""Resampling schemes, one signature: ``(rng_key, weights, num_samples) -> indices``.

``weights`` are normalised (they sum to one; a sampler that cannot weigh
its particles passes equal weights, never NaN).  Each scheme is unbiased: the
expected number of copies of particle n is ``num_samples · weights[n]``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def _sorted_search(weights, positions):
    cdf = jnp.cumsum(weights)
    cdf = cdf.at[-1].set(1.0)  # guard against round-off at the top
    idx = jnp.searchsorted(cdf, positions, side="right")
    return jnp.clip(idx, 0, weights.shape[0] - 1)


def multinomial(rng_key, weights, num_samples: int):
    """Independent draws from the categorical distribution of ``weights``."""
    u = jax.random.uniform(rng_key, (num_samples,))
    return _sorted_search(weights, jnp.sort(u))


def systematic(rng_key, weights, num_samples: int):
    """One uniform offset, ``num_samples`` evenly spaced positions."""
    u = jax.random.uniform(rng_key, ())
    return _sorted_search(weights, (u + jnp.arange(num_samples)) / num_samples)


def stratified(rng_key, weights, num_samples: int):
    """One uniform draw in each of ``num_samples`` equal strata."""
    u = jax.random.uniform(rng_key, (num_samples,))
    return _sorted_search(weights, (u + jnp.arange(num_samples)) / num_samples)


def residual(rng_key, weights, num_samples: int):
    """``floor(M wₙ)`` copies of each particle, the rest multinomially from
    the residual weights."""
    n = weights.shape[0]
    scaled = num_samples * weights
    counts = jnp.floor(scaled).astype(jnp.int32)
    rest = num_samples - counts.sum()
    resid = scaled - counts
    resid = jnp.where(rest > 0, resid / jnp.maximum(resid.sum(), 1e-30), jnp.full(n, 1.0 / n))
    # Deterministic part: particle n repeated counts[n] times, as the first
    # counts.sum() slots; the remaining slots are residual draws.
    det = jnp.repeat(jnp.arange(n), counts, total_repeat_length=num_samples)
    extra = _sorted_search(resid, jax.random.uniform(rng_key, (num_samples,)))
    slot = jnp.arange(num_samples)
    return jnp.where(slot < counts.sum(), det, extra)


SCHEMES = {"systematic": systematic, "multinomial": multinomial, "stratified": stratified, "residual": residual}


def scheme(name: str):
    """The scheme called ``name`` (one of :data:`SCHEMES`); ValueError naming them otherwise."""
    if not isinstance(name, str) or name not in SCHEMES:
        raise ValueError(f"resampling {name!r}: expected one of {', '.join(SCHEMES)}")
    return SCHEMES[name]
