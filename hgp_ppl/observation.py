"""Observation models: ``log_likelihood(markers_mm, observation, position)``.

An :class:`Observation` holds the observed marker positions (15, 3) in mm for
3D, or (15, 2) image positions for 2D, and a mask (15,) with 1 for observed
markers and 0 for missing ones.  Each model is a small frozen dataclass whose
``log_likelihood`` is a pure JAX function, so it runs under ``jit`` and
``vmap`` over particles and frames.

- :class:`Markers3D`: ``−Σ_m mask_m ‖x_m − z_m‖² / (2σ²)`` (the paper's §5.1
  weighting function, from the sum of squared 3D distances);
- :class:`Orthographic2D`: the same on an orthographic projection; the image
  plane is the CMU frame's (z, y), in mm times ``scale``, and the hypothesis'
  pelvis is placed horizontally at the observation's anchor plus
  ``position["pelvis_offset"]`` (mm);
  with ``truncate_mm`` a marker's contribution stops growing beyond that
  distance (§5.3: 300 mm).

An observation model may have *free parameters* of its own, which join the
model's position: ``free_parameters`` is ``{name: sd}``, each a scalar with
prior N(0, sd²) (``log_prior``, ``sample_prior``), and the APF disperses
each with its sd rescaled like the latent noise.  For :class:`Orthographic2D`
this is the pelvis' horizontal image offset (§5.2) *relative to an anchor read
off the observation* (the observed pelvis, or the mean of the observed
markers), so the prior does not depend on the data.

Observation models are PyTrees (their numbers are leaves, their switches
static), so a model that holds one can be passed into jitted functions.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

LOG_2PI = float(np.log(2 * np.pi))


class Observation(NamedTuple):
    points: jnp.ndarray  # (M, 3) or (M, 2)
    mask: jnp.ndarray  # (M,) 1.0 observed, 0.0 missing


def observe(points, mask=None) -> Observation:
    points = jnp.asarray(points)
    mask = jnp.ones(points.shape[:-1]) if mask is None else jnp.asarray(mask, points.dtype)
    return Observation(points, mask)


def _squared(d2, truncate_mm):
    return d2 if truncate_mm is None else jnp.minimum(d2, truncate_mm**2)


class _NoFreeParameters:
    free_parameters: ClassVar[dict] = {}

    def log_prior(self, position):
        return 0.0

    def sample_prior(self, rng_key) -> dict:
        return {}


@dataclass(frozen=True)
class Markers3D(_NoFreeParameters):
    sigma_mm: float = 50.0
    truncate_mm: float | None = None
    dims: int = 3

    def log_likelihood(self, markers_mm, observation: Observation, position=None):
        d2 = jnp.sum((markers_mm - observation.points) ** 2, axis=-1)
        return -0.5 * jnp.sum(observation.mask * _squared(d2, self.truncate_mm)) / self.sigma_mm**2

    def render(self, markers_mm, position=None, observation=None):
        return markers_mm


@dataclass(frozen=True)
class Orthographic2D:
    sigma_mm: float = 10.0
    scale: float = 1.0
    truncate_mm: float | None = None
    dims: int = 2
    offset_dispersion_mm: float = 50.0  # prior sd of the pelvis offset, and its dispersion at layer 1

    @property
    def free_parameters(self) -> dict:
        return {"pelvis_offset": self.offset_dispersion_mm}

    def log_prior(self, position):
        """N(0, sd²) on the pelvis offset (relative to the anchor)."""
        sd = self.offset_dispersion_mm
        return -0.5 * ((position["pelvis_offset"] / sd) ** 2 + LOG_2PI) - np.log(sd)

    def sample_prior(self, rng_key) -> dict:
        return {"pelvis_offset": self.offset_dispersion_mm * jax.random.normal(rng_key, ())}

    def anchor(self, observation):
        """The pelvis' horizontal position (mm) read off the observation: the
        observed pelvis (marker 0) or, if it is missing, the mean of the
        observed markers."""
        u, m = observation.points[..., 0], observation.mask
        mean_u = jnp.sum(u * m, -1) / jnp.maximum(jnp.sum(m, -1), 1.0)
        return jnp.where(m[..., 0] > 0, u[..., 0], mean_u) / self.scale

    def offset(self, position, observation):
        """The hypothesis' horizontal pelvis position (mm): anchor + offset."""
        return self.anchor(observation) + position["pelvis_offset"]

    def render(self, markers_mm, position=None, observation=None):
        """Image positions (M, 2) = scale · (z + pelvis position, y); without a
        position and observation, the pelvis stays where the markers put it."""
        u = markers_mm[..., 2]
        if position is not None and observation is not None:
            u = u + self.offset(position, observation)
        return self.scale * jnp.stack([u, markers_mm[..., 1]], axis=-1)

    def log_likelihood(self, markers_mm, observation: Observation, position=None):
        d2 = jnp.sum((self.render(markers_mm, position, observation) - observation.points) ** 2, axis=-1)
        return -0.5 * jnp.sum(observation.mask * _squared(d2, self.truncate_mm)) / self.sigma_mm**2


jax.tree_util.register_dataclass(Markers3D, data_fields=["sigma_mm"], meta_fields=["truncate_mm", "dims"])
jax.tree_util.register_dataclass(Orthographic2D, data_fields=["sigma_mm", "scale"],
                                 meta_fields=["truncate_mm", "dims", "offset_dispersion_mm"])
