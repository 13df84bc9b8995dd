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


class Anchored(NamedTuple):
    """An observation with a track's state for one frame: the camera models
    (:class:`Perspective`, :class:`~hgp_ppl.weak_perspective.WeakPerspective`)
    centre their root and heading priors on it instead of on the anchor they
    read off the keypoints (docs/from-keypoints.md, "Tracking").  Build it
    with :func:`anchored`."""

    points: jnp.ndarray  # (M, 2)
    mask: jnp.ndarray  # (M,)
    root: jnp.ndarray  # (3,) world mm: the root's prior centre
    heading: jnp.ndarray  # () radians about +y: the heading's prior centre
    scale: jnp.ndarray  # () px/mm, weak perspective only (ignored by Perspective)


def anchored(observation: Observation, root, heading, scale=1.0) -> Anchored:
    """``observation`` with the prior centres ``root`` (3,) mm, ``heading``
    () rad and ``scale`` () px/mm (batched alike under ``jax.vmap``)."""
    dtype = observation.points.dtype
    return Anchored(observation.points, observation.mask, jnp.asarray(root, dtype), jnp.asarray(heading, dtype),
                    jnp.asarray(scale, dtype))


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
    """3D markers (mm) observed directly: the log-likelihood is ``−½ Σ_observed
    min(‖m − z‖², τ²) / σ²`` (σ = ``sigma_mm``, τ = ``truncate_mm``, None: no
    truncation).  No free parameters."""

    sigma_mm: float = 50.0
    truncate_mm: float | None = None
    dims: int = 3

    def log_likelihood(self, markers_mm, observation: Observation, position=None):
        """The log-likelihood of ``observation`` given markers (15, 3) mm: a scalar."""
        return -0.5 * _masked_sum_of_squares(markers_mm, observation, self.truncate_mm) / self.sigma_mm**2

    def render(self, markers_mm, position=None, observation=None):
        """The markers (15, 3) mm as they are."""
        return markers_mm


@dataclass(frozen=True)
class Orthographic2D:
    """2D observations: the markers seen side on, ``scale`` · (z + pelvis
    position, y), with the pelvis' horizontal position a free parameter
    (``pelvis_offset``, mm, relative to the observation's :meth:`anchor`; prior
    N(0, ``offset_dispersion_mm``²)).  The log-likelihood is ``−½ Σ_observed
    min(‖u − z‖², τ²) / σ²`` (σ = ``sigma_mm``, τ = ``truncate_mm``)."""

    sigma_mm: float = 10.0
    scale: float = 1.0
    truncate_mm: float | None = None
    dims: int = 2
    offset_dispersion_mm: float = 50.0  # prior sd of the pelvis offset, and its dispersion at layer 1

    @property
    def free_parameters(self) -> dict:
        """``{"pelvis_offset": offset_dispersion_mm}``: name -> prior and dispersion sd (mm)."""
        return {"pelvis_offset": self.offset_dispersion_mm}

    def log_prior(self, position):
        """N(0, sd²) on the pelvis offset (relative to the anchor)."""
        sd = self.offset_dispersion_mm
        return -0.5 * ((position["pelvis_offset"] / sd) ** 2 + LOG_2PI) - np.log(sd)

    def sample_prior(self, rng_key) -> dict:
        """One draw of the pelvis offset from N(0, ``offset_dispersion_mm``²): ``{"pelvis_offset": ()}``."""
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
        """The log-likelihood of ``observation`` given markers (15, 3) mm, rendered
        with ``position``'s pelvis offset (without a position, where the markers put it)."""
        rendered = self.render(markers_mm, position, observation)
        return -0.5 * _masked_sum_of_squares(rendered, observation, self.truncate_mm) / self.sigma_mm**2


jax.tree_util.register_dataclass(Markers3D, data_fields=["sigma_mm"], meta_fields=["truncate_mm", "dims"])
jax.tree_util.register_dataclass(Orthographic2D, data_fields=["sigma_mm", "scale"],
                                 meta_fields=["truncate_mm", "dims", "offset_dispersion_mm"])


# ---------------------------------------------------------------- a real (pinhole) camera

#: Nominal height (mm) above the ankles of each of the 15 markers for a
#: standing adult with the arms down (CMU subject 35's proportions: head to
#: ankle about 1.56 m), used only by :meth:`Perspective.anchor` to guess the
#: depth of the person from the pixel extent of the observed keypoints.
NOMINAL_HEIGHT_MM = (930.0, 825.0, 825.0, 430.0, 430.0, 0.0, 0.0, 1275.0, 1565.0,
                     1320.0, 1320.0, 1040.0, 1040.0, 800.0, 800.0)
#: The root (the pelvis marker) above the hips' midpoint, nominal (mm).
PELVIS_ABOVE_HIPS_MM = 105.0
#: A hypothesis' marker closer to the camera plane than this (or behind it)
#: has no image: it costs ``BEHIND_PX`` pixels of error (finite, so the
#: likelihood and its gradient stay finite).
MIN_DEPTH_MM = 100.0
BEHIND_PX = 1.0e4
#: Keypoint formats whose pelvis and neck are midpoints: (marker, (a, b)) pairs
#: of marker indices (:data:`hgp_ppl.kinematics.MARKER_NAMES`), as
#: :data:`hgp_ppl.keypoints.MARKER_SOURCES` makes them.
MIDPOINTS = {"coco17": ((0, (1, 2)), (7, (9, 10))), "h36m17": ()}


def _rot_y(h):
    """(..., 3, 3) rotation by ``h`` about +y: +z turns towards (sin h, 0, cos h)."""
    c, s = jnp.cos(h), jnp.sin(h)
    z, o = jnp.zeros_like(h), jnp.ones_like(h)
    return jnp.stack([jnp.stack([c, z, s], -1), jnp.stack([z, o, z], -1), jnp.stack([-s, z, c], -1)], -2)


def track_heading(position, observation):
    """The free ``heading`` plus, for an :class:`Anchored` observation, its track's heading."""
    h = position["heading"]
    return h + observation.heading if isinstance(observation, Anchored) else h


def place_markers(markers_mm, root, heading):
    """Zero-root markers (..., M, 3) turned by ``heading`` (...,) about +y and
    put with their pelvis (marker 0) at ``root`` (..., 3): world mm."""
    m = markers_mm - markers_mm[..., :1, :]
    rot = _rot_y(jnp.asarray(heading, markers_mm.dtype))
    return m @ jnp.swapaxes(rot, -1, -2) + jnp.asarray(root, markers_mm.dtype)[..., None, :]


def midpoint_markers(world, midpoints):
    """``world`` (..., M, 3) with each ``(m, (a, b))`` of ``midpoints`` replaced
    by the midpoint of markers a and b (how COCO's pelvis and neck are made)."""
    if not midpoints:
        return world
    idx = np.arange(world.shape[-2])
    a, b = idx.copy(), idx.copy()
    for m, (i, j) in midpoints:
        a[m], b[m] = i, j
    return 0.5 * (world[..., a, :] + world[..., b, :])


def pixel_log_likelihood(uv, front, observation, sigma_px, truncate_px):
    """``−½ Σ_observed min(‖uv − z‖², τ²) / σ²``; a marker not in ``front``
    costs :data:`BEHIND_PX` pixels."""
    _check_shape(uv, observation)
    seen = observation.mask > 0
    points = jnp.where(seen[..., None], observation.points, 0)
    d2 = jnp.where(front, jnp.sum((uv - points) ** 2, -1), BEHIND_PX**2)
    d2 = _squared(d2, truncate_px)
    return -0.5 * jnp.sum(jnp.where(seen, d2, 0), -1) / sigma_px**2


def observed_extent(observation):
    """``(extent_px, extent_mm, ok)``: the vertical pixel extent of the
    observed keypoints, the nominal height difference (mm) of the markers at
    its top and bottom, and whether both are large enough to read a scale
    from (at least 300 mm nominally, more than 1 px)."""
    seen = observation.mask > 0
    v = observation.points[..., 1]
    nominal = jnp.asarray(NOMINAL_HEIGHT_MM, v.dtype)
    v_lo = jnp.where(seen, v, jnp.inf)
    v_hi = jnp.where(seen, v, -jnp.inf)
    top, bottom = jnp.argmin(v_lo, -1), jnp.argmax(v_hi, -1)
    extent_px = jnp.where(jnp.any(seen, -1), jnp.max(v_hi, -1) - jnp.min(v_lo, -1), 0.0)
    extent_mm = jnp.take(nominal, top) - jnp.take(nominal, bottom)
    return extent_px, extent_mm, (extent_mm >= 300.0) & (extent_px > 1.0)


def root_pixel(observation, midpoints):
    """``(uv, lift_mm)``: the pixel the root is anchored at (the observed
    pelvis, else the hips' midpoint, else the mean of the observed keypoints)
    and how far (mm) the root lies above it (the nominal root-above-hips
    height where the pelvis is the hips' midpoint)."""
    seen = observation.mask > 0
    pts = jnp.where(seen[..., None], observation.points, 0)
    mean = jnp.sum(pts, -2) / jnp.maximum(jnp.sum(seen, -1), 1)[..., None]
    hips = 0.5 * (pts[..., 1, :] + pts[..., 2, :])
    both = seen[..., 1] & seen[..., 2]
    uv = jnp.where(seen[..., :1], pts[..., 0, :], jnp.where(both[..., None], hips, mean))
    derived = any(m == 0 for m, _ in midpoints)
    lift = jnp.where(seen[..., 0] if derived else both & ~seen[..., 0], PELVIS_ABOVE_HIPS_MM, 0.0)
    return uv, lift


class GaussianFreeParameters:
    """``log_prior`` and ``sample_prior`` for a model whose ``free_parameters``
    ``{name: sd}`` each have the prior N(0, sd²), independently."""

    def log_prior(self, position):
        """Σ over the free parameters of log N(position[name]; 0, sd²)."""
        total = 0.0
        for name, sd in self.free_parameters.items():
            total = total - 0.5 * ((position[name] / sd) ** 2 + LOG_2PI) - np.log(sd)
        return total

    def sample_prior(self, rng_key) -> dict:
        """One draw of every free parameter: ``{name: sd · N(0, 1)}``."""
        names = self.free_parameters
        keys = jax.random.split(rng_key, len(names))
        return {name: sd * jax.random.normal(k, ()) for k, (name, sd) in zip(keys, names.items())}


@dataclass(frozen=True)
class Perspective(GaussianFreeParameters):
    """2D keypoints (pixels) seen through a known pinhole camera
    (:class:`hgp_ppl.camera.Camera`: ``X_c = R X_w + t``, ``u = fx X_c/Z_c +
    cx``, ``v = fy Y_c/Z_c + cy``), the person's root position and heading
    unknown (docs/from-keypoints.md).

    A hypothesis' zero-root markers ``m`` (the pelvis at the root) are placed
    in the world as ``X = a + (root_x, root_y, root_z) + R_y(heading)·(m −
    m_pelvis)`` with ``a`` the anchor read off the observation
    (:meth:`anchor`), and projected; the log-likelihood is ``−½ Σ_observed
    min(‖u − z‖², τ²) / σ²`` (τ = ``truncate_px``, None: no truncation).  A
    marker less than :data:`MIN_DEPTH_MM` in front of the camera costs
    :data:`BEHIND_PX` pixels of error.

    Free parameters (prior N(0, sd²) each): ``root_x``, ``root_z`` (mm, sd
    ``root_sd_mm``), ``root_y`` (mm, sd ``height_sd_mm``) and ``heading``
    (radians about world +y, sd ``heading_sd``: π by default, so the APF's
    initial draws cover every heading).  ``midpoints``: markers rendered as
    the midpoint of two others, as the keypoint format derives them
    (:data:`MIDPOINTS`; :meth:`for_camera` fills it from the format).
    Build it with :meth:`for_camera`."""

    R: np.ndarray
    t: np.ndarray
    fx: float
    fy: float
    cx: float
    cy: float
    sigma_px: float = 5.0
    truncate_px: float | None = None
    dims: int = 2
    midpoints: tuple = ()
    root_sd_mm: float = 100.0
    height_sd_mm: float = 100.0
    heading_sd: float = float(np.pi)
    default_depth_mm: float = 4000.0

    @classmethod
    def for_camera(cls, camera, format: str | None = None, **kwargs) -> Perspective:
        """The model for ``camera`` (a :class:`~hgp_ppl.camera.Camera`) and
        keypoints of ``format`` (``coco17``: the pelvis and neck are the
        midpoints of the hips and the shoulders)."""
        mid = MIDPOINTS.get(format, ()) if format is not None else ()
        return cls(R=np.asarray(camera.R, np.float64), t=np.asarray(camera.t, np.float64), fx=float(camera.fx),
                   fy=float(camera.fy), cx=float(camera.cx), cy=float(camera.cy), midpoints=tuple(mid), **kwargs)

    @property
    def free_parameters(self) -> dict:
        """``{root_x, root_y, root_z, heading}`` -> prior and dispersion sd
        (``root_sd_mm``, ``height_sd_mm``, ``root_sd_mm`` mm; ``heading_sd`` radians)."""
        return {"root_x": self.root_sd_mm, "root_y": self.height_sd_mm, "root_z": self.root_sd_mm,
                "heading": self.heading_sd}

    # -------------------------------------------------------- the anchor

    def _ray_point(self, uv, depth):
        """The world point (mm) at camera depth ``depth`` on the ray through pixel ``uv``."""
        dtype = jnp.result_type(uv, float)
        R, t = jnp.asarray(self.R, dtype), jnp.asarray(self.t, dtype)
        d = jnp.stack([(uv[..., 0] - self.cx) / self.fx, (uv[..., 1] - self.cy) / self.fy,
                       jnp.ones_like(uv[..., 0])], -1)
        Xc = depth[..., None] * d
        return (Xc - t) @ R  # Rᵀ (X_c − t), row vectors

    def anchor_depth(self, observation):
        """Camera depth (mm) guessed from the observation: ``fy · H / h`` with
        ``h`` the vertical pixel extent of the observed keypoints and ``H`` the
        nominal height difference (:data:`NOMINAL_HEIGHT_MM`) between the
        markers lowest and highest in the image; ``default_depth_mm`` when
        fewer than two markers, or markers less than 300 mm apart nominally,
        are observed."""
        extent_px, extent_mm, ok = observed_extent(observation)
        return jnp.where(ok, self.fy * extent_mm / jnp.where(ok, extent_px, 1.0), self.default_depth_mm)

    def anchor(self, observation):
        """The world point (mm, (3,)) that the root offsets are relative to,
        read off the observation only: on the ray through the observed pelvis
        pixel (else the midpoint of the observed hips, else the mean of the
        observed keypoints), at :meth:`anchor_depth`."""
        uv, lift = root_pixel(observation, self.midpoints)
        point = self._ray_point(uv, self.anchor_depth(observation))
        return point + jnp.stack([jnp.zeros_like(lift), lift, jnp.zeros_like(lift)], -1).astype(point.dtype)

    def root_position(self, position, observation):
        """The hypothesis' root (pelvis) position in the world, mm (3,): the
        anchor (or, for an :class:`Anchored` observation, its track's root)
        plus the offsets."""
        a = observation.root if isinstance(observation, Anchored) else self.anchor(observation)
        return a + jnp.stack([position["root_x"], position["root_y"], position["root_z"]], -1).astype(a.dtype)

    offset = root_position  # what estimate._reproject reports as the image offset

    def heading(self, position, observation):
        """The hypothesis' heading (radians about +y): the free parameter, plus
        the track's heading for an :class:`Anchored` observation."""
        return track_heading(position, observation)

    # -------------------------------------------------------- rendering

    def world_markers(self, markers_mm, position, observation):
        """The zero-root markers turned by the heading and placed at the root position (world, mm)."""
        return place_markers(markers_mm, self.root_position(position, observation), self.heading(position, observation))

    def _pixels(self, world):
        dtype = world.dtype
        R, t = jnp.asarray(self.R, dtype), jnp.asarray(self.t, dtype)
        world = midpoint_markers(world, self.midpoints)
        Xc = world @ R.T + t
        Z = Xc[..., 2]
        front = Z > MIN_DEPTH_MM
        safe = jnp.where(front, Z, 1.0)
        uv = jnp.stack([self.fx * Xc[..., 0] / safe + self.cx, self.fy * Xc[..., 1] / safe + self.cy], -1)
        return jnp.where(front[..., None], uv, 0.0), front

    def scale(self, position, observation):
        """A pinhole camera has no weak-perspective scale: 1 (the trackers' shared interface)."""
        return jnp.ones_like(jnp.asarray(position["heading"]))

    def pixels(self, world, scale=None):
        """Pixels (..., M, 2) of world points (..., M, 3); NaN at or behind the camera."""
        uv, front = self._pixels(world)
        return jnp.where(front[..., None], uv, jnp.nan)

    def render(self, markers_mm, position=None, observation=None):
        """Pixels (M, 2) of the hypothesis (NaN for a marker at or behind the
        camera); without a position and observation, the markers are taken as
        world points as they are."""
        world = markers_mm if position is None or observation is None else \
            self.world_markers(markers_mm, position, observation)
        uv, front = self._pixels(world)
        return jnp.where(front[..., None], uv, jnp.nan)

    def log_likelihood(self, markers_mm, observation: Observation, position=None):
        """The log-likelihood of ``observation`` given zero-root markers (15, 3) mm placed
        by ``position`` (without a position: taken as world points): a scalar."""
        world = markers_mm if position is None else self.world_markers(markers_mm, position, observation)
        uv, front = self._pixels(world)
        return pixel_log_likelihood(uv, front, observation, self.sigma_px, self.truncate_px)


jax.tree_util.register_dataclass(
    Perspective, data_fields=["R", "t", "fx", "fy", "cx", "cy", "sigma_px"],
    meta_fields=["truncate_px", "dims", "midpoints", "root_sd_mm", "height_sd_mm", "heading_sd",
                 "default_depth_mm"])
