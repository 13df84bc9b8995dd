"""Observation models: ``log_likelihood(markers_mm, observation, trace)``.

An :class:`Observation` holds the observed marker positions (15, 3) in mm for
3D, or (15, 2) image positions for 2D, and a mask (15,) with 1 for observed
markers and 0 for missing ones.  Each model is a small frozen dataclass whose
``log_likelihood`` is a pure JAX function, so it runs under ``jit`` and
``vmap`` over particles and frames.

- :class:`Markers3D`: ``−Σ_m mask_m ‖x_m − z_m‖² / (2σ²)`` (the paper's §5.1
  weighting function, from the sum of squared 3D distances);
- :class:`Orthographic2D`: the same on an orthographic projection; the image
  plane is the CMU frame's (z, y), in mm times ``scale``, and the hypothesis'
  pelvis may be shifted horizontally by ``trace["pelvis_offset"]`` (mm);
  with ``truncate_mm`` a marker's contribution stops growing beyond that
  distance (§5.3: 300 mm).

An observation model may ask the sampler for extra per-particle parameters:
``particle_parameters(observation)`` returns ``{name: (initial value,
dispersion sd)}``; the APF initialises each particle's value with that sd and
disperses it at every layer with the same rescaling as the latent noise.
For :class:`Orthographic2D` this is the pelvis' horizontal image position
(§5.2), initialised from the observed pelvis.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax.numpy as jnp


class Observation(NamedTuple):
    points: jnp.ndarray  # (M, 3) or (M, 2)
    mask: jnp.ndarray  # (M,) 1.0 observed, 0.0 missing


def observe(points, mask=None) -> Observation:
    points = jnp.asarray(points)
    mask = jnp.ones(points.shape[:-1]) if mask is None else jnp.asarray(mask, points.dtype)
    return Observation(points, mask)


def _squared(d2, truncate_mm):
    return d2 if truncate_mm is None else jnp.minimum(d2, truncate_mm**2)


@dataclass(frozen=True)
class Markers3D:
    sigma_mm: float = 50.0
    truncate_mm: float | None = None
    dims: int = 3

    def log_likelihood(self, markers_mm, observation: Observation, trace=None):
        d2 = jnp.sum((markers_mm - observation.points) ** 2, axis=-1)
        return -0.5 * jnp.sum(observation.mask * _squared(d2, self.truncate_mm)) / self.sigma_mm**2

    def render(self, markers_mm, trace=None):
        return markers_mm

    def particle_parameters(self, observation) -> dict:
        return {}


@dataclass(frozen=True)
class Orthographic2D:
    sigma_mm: float = 10.0
    scale: float = 1.0
    truncate_mm: float | None = None
    dims: int = 2
    offset_dispersion_mm: float = 50.0  # sd of the pelvis-offset particle parameter at layer 1

    def particle_parameters(self, observation) -> dict:
        """The pelvis' horizontal offset (mm), from the observed pelvis (marker
        0) or, if it is missing, the mean of the observed markers."""
        u, m = observation.points[:, 0], observation.mask
        mean_u = jnp.sum(u * m) / jnp.maximum(jnp.sum(m), 1.0)
        start = jnp.where(m[0] > 0, u[0], mean_u) / self.scale
        return {"pelvis_offset": (start, self.offset_dispersion_mm)}

    def render(self, markers_mm, trace=None):
        """Image positions (M, 2) = scale · (z + pelvis offset, y)."""
        offset = 0.0 if trace is None or "pelvis_offset" not in trace else trace["pelvis_offset"]
        u = markers_mm[..., 2] + offset
        return self.scale * jnp.stack([u, markers_mm[..., 1]], axis=-1)

    def log_likelihood(self, markers_mm, observation: Observation, trace=None):
        d2 = jnp.sum((self.render(markers_mm, trace) - observation.points) ** 2, axis=-1)
        return -0.5 * jnp.sum(observation.mask * _squared(d2, self.truncate_mm)) / self.sigma_mm**2
