"""Observation models: ``log_likelihood(markers_mm, observation, position)``.

An :class:`Observation` holds the observed marker positions (15, 3) in mm for
3D, or (15, 2) image positions for 2D, and a mask (15,) with 1 for observed
markers and 0 for missing ones.  Each model is a small frozen dataclass whose
``log_likelihood`` is a pure JAX function, so it runs under ``jit`` and
``vmap`` over particles and frames.

Make observations with :func:`observe`, one frame at a time (a batch of
frames: ``jax.vmap(observe)(points, masks)``).  A non-finite point (NaN, as
motion capture marks a missing marker, or ±inf) means *missing*: its mask is
set to 0 and the point stored as 0, so nothing non-finite enters a
likelihood.  Masks are 0/1 (or booleans); anything else, and points that are
not one frame's ``(M, d)``, is a :class:`ValueError` (the values are checked
where they are concrete, not inside ``jit``/``vmap``).  The likelihoods only
ever read observed markers (``mask > 0``), so even an :class:`Observation`
built by hand with NaN at a masked marker is safe, and they refuse (at trace
time) an observation whose shape does not match the model's markers.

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
    """One frame (or, batched, several): build it with :func:`observe`."""

    points: jnp.ndarray  # (M, 3) or (M, 2); 0 where missing
    mask: jnp.ndarray  # (M,) 1.0 observed, 0.0 missing


def _concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)


def observe(points, mask=None) -> Observation:
    """The observation of ONE frame: ``points`` (M, d), ``mask`` (M,) of 0/1 or
    booleans (default: every marker observed).

    Non-finite points are unobserved: their mask becomes 0 and they are
    stored as 0.  Raises ValueError for points that are not (M, d), a mask
    that is not (M,), or mask values other than 0 and 1 (checked when they
    are concrete; under ``jax.vmap``/``jit`` only the shapes are).
    """
    points = jnp.asarray(points)
    if not jnp.issubdtype(points.dtype, jnp.floating):
        points = points.astype(jnp.result_type(float))
    if points.ndim != 2 or 0 in points.shape:
        hint = " (for a batch of frames use jax.vmap(observe))" if points.ndim > 2 else ""
        raise ValueError(f"observe: points must be one frame's (markers, dims) array, e.g. (15, 3), "
                         f"got shape {tuple(points.shape)}{hint}")
    num = points.shape[0]
    if mask is None:
        mask = jnp.ones(num, points.dtype)
    else:
        mask = jnp.asarray(mask)
        if mask.shape != (num,):
            raise ValueError(f"observe: mask must have shape ({num},), one entry per marker, "
                             f"got {tuple(mask.shape)}")
        if _concrete(mask) and mask.dtype != bool:
            values = np.asarray(mask)
            bad = ~((values == 0) | (values == 1))
            if bad.any():
                raise ValueError(f"observe: mask values must be 0 (missing) or 1 (observed), got "
                                 f"{values[bad][0].item()!r} at marker {int(np.flatnonzero(bad)[0])}")
        mask = mask.astype(points.dtype)
    finite = jnp.all(jnp.isfinite(points), axis=-1)
    mask = jnp.where(finite, mask, 0).astype(points.dtype)
    points = jnp.where(finite[:, None], points, 0).astype(points.dtype)
    return Observation(points, mask)


def _squared(d2, truncate_mm):
    return d2 if truncate_mm is None else jnp.minimum(d2, truncate_mm**2)


def _check_shape(rendered, observation: Observation):
    """Static (trace-time) check: the observation's points are the model's (M, d), its mask (M,)."""
    points, mask = jnp.shape(observation.points), jnp.shape(observation.mask)
    want = tuple(jnp.shape(rendered)[-2:])
    if tuple(points[-2:]) != want or tuple(mask[-1:]) != want[:1]:
        raise ValueError(f"observation of points {tuple(points)} and mask {tuple(mask)} for a model of "
                         f"{want[0]} markers in {want[1]}D: expected points {want} and mask ({want[0]},)")


def _masked_sum_of_squares(rendered, observation: Observation, truncate_mm):
    """Σ over observed markers (mask > 0) of the (truncated) squared distance.
    Missing markers are never multiplied in, so a NaN there cannot leak (nor
    into a gradient: their points are replaced before the difference)."""
    _check_shape(rendered, observation)
    seen = observation.mask > 0
    points = jnp.where(seen[..., None], observation.points, 0)
    d2 = jnp.sum((rendered - points) ** 2, axis=-1)
    return jnp.sum(jnp.where(seen, _squared(d2, truncate_mm), 0), axis=-1)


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
        return -0.5 * _masked_sum_of_squares(markers_mm, observation, self.truncate_mm) / self.sigma_mm**2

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
        seen = observation.mask > 0
        u = jnp.where(seen, observation.points[..., 0], 0)  # a missing marker's value is never read
        mean_u = jnp.sum(u, -1) / jnp.maximum(jnp.sum(seen, -1), 1)
        return jnp.where(seen[..., 0], u[..., 0], mean_u) / self.scale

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
        rendered = self.render(markers_mm, position, observation)
        return -0.5 * _masked_sum_of_squares(rendered, observation, self.truncate_mm) / self.sigma_mm**2


jax.tree_util.register_dataclass(Markers3D, data_fields=["sigma_mm"], meta_fields=["truncate_mm", "dims"])
jax.tree_util.register_dataclass(Orthographic2D, data_fields=["sigma_mm", "scale"],
                                 meta_fields=["truncate_mm", "dims", "offset_dispersion_mm"])
