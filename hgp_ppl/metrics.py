"""Error measures, in millimetres (docs/reproduce-novel-pose.md).

- marker error of a pose: mean over the 15 markers of the Euclidean distance
  to the ground-truth marker;
- optimistic error: the smallest marker error over a particle set;
- weighted error: Σₙ πₙ · marker error of particle n (normalised weights);
- expected-pose error: the marker error of E[x] = Σₙ πₙ xₙ (joint-angle space).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def marker_error_mm(markers_mm, truth_mm, mask=None):
    """Mean Euclidean distance (mm) over markers; ``(..., M, 3)`` -> ``(...)``.

    NumPy in, NumPy out (scoring on the host compiles nothing); JAX arrays,
    traced ones included, give a JAX array."""
    xp = jnp if any(isinstance(a, jax.Array) for a in (markers_mm, truth_mm, mask)) else np
    d = xp.linalg.norm(xp.asarray(markers_mm) - xp.asarray(truth_mm), axis=-1)
    if mask is None:
        return d.mean(-1)
    mask = xp.broadcast_to(xp.asarray(mask, d.dtype), d.shape)
    return xp.sum(d * mask, -1) / xp.sum(mask, -1)


#: Marker groups for per-body-part errors (the groups of docs/combined-pose.md).
BODY_PARTS: dict[str, tuple[str, ...]] = {
    "torso_head": ("pelvis", "lhip", "rhip", "neck", "head"),
    "left_arm": ("lshoulder", "lelbow", "lwrist"),
    "right_arm": ("rshoulder", "relbow", "rwrist"),
    "left_leg": ("lknee", "lfoot"),
    "right_leg": ("rknee", "rfoot"),
}


def three_errors_mm(particle_points, weights, expected_points, truth, mask=None):
    """Per frame (optimistic, weighted, expected) errors, batched over frames:
    ``particle_points`` (F, N, M, d), ``weights`` (F, N), ``expected_points``
    (F, M, d), ``truth`` (F, M, d), ``mask`` (F, M) or None."""
    particle_points, expected_points, truth = (np.asarray(a) for a in (particle_points, expected_points, truth))
    mask = None if mask is None else np.asarray(mask)
    err = marker_error_mm(particle_points, truth[:, None], None if mask is None else mask[:, None, :])
    w = np.asarray(weights) / np.sum(weights, axis=1, keepdims=True)
    exp = marker_error_mm(expected_points, truth, mask)
    return err.min(1), (w * err).sum(1), exp
