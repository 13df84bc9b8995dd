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


# ---------------------------------------------------------------- MPJPE and PA-MPJPE (docs/keypoints.md)


def _joint_arrays(pred, truth, mask):
    pred = np.asarray(pred, dtype=np.float64)
    truth = np.asarray(truth, dtype=np.float64)
    if pred.shape != truth.shape or pred.ndim < 2 or pred.shape[-1] != 3:
        raise ValueError(f"expected pred and truth of one shape (..., J, 3), got {pred.shape} and {truth.shape}")
    w = np.ones(pred.shape[:-1]) if mask is None else np.broadcast_to(np.asarray(mask, dtype=np.float64),
                                                                          pred.shape[:-1])
    return pred, truth, w


def mpjpe_mm(pred, truth, mask=None) -> np.ndarray:
    """Mean per-joint position error (mm): the mean over joints of the
    Euclidean distance ``‖pred_j − truth_j‖``, ``(..., J, 3)`` -> ``(...)``
    (one value per frame).  ``mask`` ``(..., J)``: only joints with a true /
    nonzero mask count (NaN where a frame has none).  NumPy."""
    pred, truth, w = _joint_arrays(pred, truth, mask)
    d = np.linalg.norm(pred - truth, axis=-1)
    d = np.where(w > 0, d, 0.0)  # a NaN at a masked-out joint does not leak in
    with np.errstate(invalid="ignore", divide="ignore"):
        return (d * (w > 0)).sum(-1) / (w > 0).sum(-1)


def procrustes_align(pred, truth, mask=None):
    """The similarity transform (scale ``s``, rotation ``R``, translation ``t``)
    taking ``pred`` onto ``truth`` in the least-squares sense, per frame:
    ``(aligned, s, R, t)`` with ``aligned = s · pred @ Rᵀ + t``.

    Umeyama's closed form (1991) on the joints where ``mask`` is true: with
    centred points and ``Σ = Σ_j ỹ_j x̃_jᵀ / n = U D Vᵀ``, ``R = U S Vᵀ``,
    ``S = diag(1, 1, sign(det U · det V))`` (so ``det R = +1``: the best
    *rotation*, never a reflection), ``s = tr(D S) / σ²_x`` and
    ``t = μ_y − s R μ_x``.  Shapes: ``(..., J, 3)`` -> ``(..., J, 3)``,
    ``(...)``, ``(..., 3, 3)``, ``(..., 3)``.  A frame whose pred joints all
    coincide gets ``s = 0``."""
    pred, truth, w = _joint_arrays(pred, truth, mask)
    w = (w > 0).astype(np.float64)
    n = w.sum(-1)[..., None]
    with np.errstate(invalid="ignore", divide="ignore"):
        x = np.where(w[..., None] > 0, pred, 0.0)
        y = np.where(w[..., None] > 0, truth, 0.0)
        mu_x = (x * w[..., None]).sum(-2) / n
        mu_y = (y * w[..., None]).sum(-2) / n
        xc = (x - mu_x[..., None, :]) * w[..., None]
        yc = (y - mu_y[..., None, :]) * w[..., None]
        cov = np.einsum("...ji,...jk->...ik", yc, xc) / n[..., None]
        var_x = (xc ** 2).sum((-2, -1)) / n[..., 0]
    cov = np.nan_to_num(cov)
    U, D, Vt = np.linalg.svd(cov)
    sign = np.sign(np.linalg.det(U) * np.linalg.det(Vt))
    sign = np.where(sign == 0, 1.0, sign)
    S = np.ones(D.shape)
    S[..., 2] = sign
    R = np.einsum("...ij,...j,...jk->...ik", U, S, Vt)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(var_x > 0, (D * S).sum(-1) / np.where(var_x > 0, var_x, 1.0), 0.0)
    s = np.where(n[..., 0] > 0, s, np.nan)
    t = mu_y - s[..., None] * np.einsum("...ij,...j->...i", R, mu_x)
    aligned = s[..., None, None] * np.einsum("...ij,...kj->...ki", R, pred) + t[..., None, :]
    return aligned, s, R, t


def pa_mpjpe_mm(pred, truth, mask=None) -> np.ndarray:
    """MPJPE (mm) after the similarity Procrustes alignment of ``pred`` onto
    ``truth`` per frame (:func:`procrustes_align`: rotation, translation and
    scale fitted and scored on the joints ``mask`` keeps), ``(..., J, 3)`` ->
    ``(...)``."""
    aligned, _, _, _ = procrustes_align(pred, truth, mask)
    return mpjpe_mm(aligned, truth, mask)
