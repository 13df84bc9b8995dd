"""Host arrays to JAX arrays without compiling anything.

In eager code, ``jnp.asarray`` of a NumPy array (or an op given one) stages
it into JAX with a small compiled program per shape and dtype: a model built
from a file paid for dozens of them on every run, each traced, lowered and
looked up in the compilation cache.  ``jax.device_put`` of an array already
in JAX's dtype is a plain copy.
"""

from __future__ import annotations

import jax
import numpy as np


def to_device(tree, dtype=None):
    """Every array of ``tree`` (NumPy arrays, scalars, lists) as a JAX array of
    JAX's default dtype for it (float32 unless x64 is on), or of ``dtype``."""

    def one(v):
        a = np.asarray(v, dtype=dtype)
        return jax.device_put(a.astype(jax.dtypes.canonicalize_dtype(a.dtype), copy=False))

    return jax.tree.map(one, tree)
