"""Synthetic observations of a test trial: what a sampler is given to estimate from.

The test frames' 15 markers are rendered with zero root (3D distances do not
depend on it) and passed through the observation model.  For a 2D model the
subject is first moved along z by its true root translation, so the image is
the orthographic (z, y) view of a subject walking past the camera, with zero
root rotation; hypotheses are rendered with zero root and a particle's pelvis
offset.  Seeded Gaussian noise is added to the rendered points, and each
frame's mask says which markers are observed.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .data import Trial
from .errors import DataError
from .kinematics import MARKER_NAMES
from .observation import observe


@dataclass(frozen=True)
class Synthesised:
    """The observations of every frame of a trial, and what they were made from."""

    truth_markers: np.ndarray = field(repr=False)  # (F, 15, 3) mm, zero root: the 3D ground truth
    image: np.ndarray = field(repr=False)  # (F, 15, d) noiseless rendering (2D: shifted along z)
    points: np.ndarray = field(repr=False)  # (F, 15, d) image plus noise: what is observed
    masks: np.ndarray = field(repr=False)  # (F, 15) float32, 1 where a marker is observed
    observations: Any = field(repr=False)  # observe(points, masks), batched over frames


def synthesise(model, trial: Trial, *, observation_model, masks, noise_mm: float | None = None,
               key) -> Synthesised:
    """Observations of every frame of ``trial`` through ``observation_model``.

    ``model`` supplies the markers (``model.markers``); ``masks`` (F, 15) the
    observed markers of each frame; ``noise_mm`` the sd of the Gaussian noise
    drawn from ``key`` (default 0 for 3D, 10 mm for 2D).  Masks must be 0/1
    (DataError otherwise); a non-finite point is unobserved (see
    :func:`hgp_ppl.observation.observe`)."""
    truth = np.asarray(model.markers_batch(jnp.asarray(trial.poses, jnp.float32)))
    n = truth.shape[0]
    masks = np.asarray(masks, dtype=np.float32)
    if masks.shape != (n, len(MARKER_NAMES)):
        raise DataError(f"masks: expected shape ({n}, {len(MARKER_NAMES)}), got {masks.shape}")
    odd = ~((masks == 0) | (masks == 1))
    if odd.any():
        f, m = np.argwhere(odd)[0]
        raise DataError(f"masks: values must be 0 (missing) or 1 (observed), got {masks[f, m].item()!r} at frame "
                        f"index {f}, marker {MARKER_NAMES[m]}")
    two_d = observation_model.dims == 2
    shifted = truth.copy()
    if two_d:  # the subject moves along z by its true root translation
        tz = trial.skeleton.root_order.index("tz")
        shifted[..., 2] += (trial.root[:, tz] * trial.skeleton.mm_per_unit)[:, None]
    noise_mm = (10.0 if two_d else 0.0) if noise_mm is None else float(noise_mm)
    image, points, observations = _render(observation_model, jnp.asarray(shifted), jnp.asarray(masks), key,
                                          jnp.float32(noise_mm))
    return Synthesised(truth_markers=truth, image=np.asarray(image), points=np.asarray(points), masks=masks,
                       observations=observations)


@partial(jax.jit, static_argnums=0)  # one compiled call: op by op this took a second or two
def _render(observation_model, shifted, masks, key, noise_mm):
    image = jax.vmap(observation_model.render)(shifted)
    points = image + noise_mm * jax.random.normal(key, image.shape, image.dtype)
    return image, points, jax.vmap(observe)(points, masks)
