"""2D keypoints without a camera: a weak-perspective model whose scale and offset are estimated.

Without a camera file nothing fixes the person's distance, so the image is
taken as a scaled orthographic view (weak perspective: a person far from the
camera compared with their own depth).  The world frame is the camera's: x to
the image's right, y up, z towards the viewer, millimetres; the pelvis lies
in the plane z = 0 (depth cannot be observed).  A world point X is seen at

    u = cx + s · X_x,    v = cy − s · X_y        (s in px/mm, image y down)

A hypothesis' zero-root markers ``m`` (pelvis at the root) are turned by the
heading about +y and hung from the root: ``X_j = r + R_y(h)(m_j − m_0)``.
Free parameters (prior N(0, sd²) each, like :class:`~hgp_ppl.observation.Perspective`'s):
``root_x``, ``root_y`` (mm in the image plane, at the anchor's scale; sd
``root_sd_mm``), ``log_scale`` (the scale's log-ratio to the anchor's; sd
``log_scale_sd``) and ``heading`` (radians, sd ``heading_sd`` = π).

The anchor is read off the keypoints, as the perspective model's is: the scale
``s₀ = h_px / H`` with ``h_px`` the vertical pixel extent of the observed
keypoints and ``H`` their nominal height difference
(:data:`~hgp_ppl.observation.NOMINAL_HEIGHT_MM`), and the root at the
observed pelvis (or the hips' midpoint, lifted by the nominal 105 mm).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from .observation import (
    MIDPOINTS,
    Anchored,
    GaussianFreeParameters,
    midpoint_markers,
    observed_extent,
    pixel_log_likelihood,
    place_markers,
    root_pixel,
    track_heading,
)


@dataclass(frozen=True)
class WeakPerspective(GaussianFreeParameters):
    """2D keypoints (pixels) seen through an unknown camera, as a scaled
    orthographic view whose scale, root offset and heading are searched
    (module docstring; docs/from-keypoints.md).  Build it with
    :meth:`for_keypoints`."""

    cx: float = 0.0
    cy: float = 0.0
    sigma_px: float = 5.0
    truncate_px: float | None = None
    dims: int = 2
    midpoints: tuple = ()
    root_sd_mm: float = 100.0
    log_scale_sd: float = 0.1
    heading_sd: float = float(np.pi)
    default_scale: float = 0.25  # px/mm where no scale can be read off the keypoints

    @classmethod
    def for_keypoints(cls, format: str | None = None, *, width: float | None = None, height: float | None = None,
                      **kwargs) -> WeakPerspective:
        """The model for keypoints of ``format`` (``coco17``: pelvis and neck
        are midpoints); ``width`` × ``height`` px put the world's origin at
        the image centre (else at pixel (0, 0))."""
        mid = MIDPOINTS.get(format, ()) if format is not None else ()
        cx = 0.0 if width is None else 0.5 * float(width)
        cy = 0.0 if height is None else 0.5 * float(height)
        return cls(cx=cx, cy=cy, midpoints=tuple(mid), **kwargs)

    @property
    def free_parameters(self) -> dict:
        """``{root_x, root_y, log_scale, heading}`` -> prior and dispersion sd
        (``root_sd_mm`` mm twice, ``log_scale_sd``, ``heading_sd`` radians)."""
        return {"root_x": self.root_sd_mm, "root_y": self.root_sd_mm, "log_scale": self.log_scale_sd,
                "heading": self.heading_sd}

    # -------------------------------------------------------- the anchor

    def anchor_scale(self, observation):
        """px/mm read off the keypoints' vertical extent (``default_scale`` where it cannot be)."""
        extent_px, extent_mm, ok = observed_extent(observation)
        return jnp.where(ok, extent_px / jnp.where(ok, extent_mm, 1.0), self.default_scale)

    def anchor(self, observation):
        """The world point (mm, (3,)) the root offsets are relative to, read
        off the observation only (z = 0)."""
        s = self.anchor_scale(observation)
        uv, lift = root_pixel(observation, self.midpoints)
        x = (uv[..., 0] - self.cx) / s
        y = -(uv[..., 1] - self.cy) / s + lift
        return jnp.stack([x, y, jnp.zeros_like(x)], -1)

    def _centre(self, observation):
        if isinstance(observation, Anchored):
            return observation.root, observation.scale
        return self.anchor(observation), self.anchor_scale(observation)

    def scale(self, position, observation):
        """The hypothesis' scale (px/mm)."""
        _, s0 = self._centre(observation)
        return s0 * jnp.exp(position["log_scale"])

    def root_position(self, position, observation):
        """The hypothesis' root in the world (mm, (3,), z = 0): its pixel stays
        where the offsets put it at the anchor's scale, whatever the scale."""
        a, s0 = self._centre(observation)
        offset = jnp.stack([position["root_x"], position["root_y"], jnp.zeros_like(position["root_x"])], -1)
        return (a + offset.astype(a.dtype)) * (s0 / self.scale(position, observation))[..., None]

    offset = root_position

    def heading(self, position, observation):
        """The hypothesis' heading (radians about +y): :func:`~hgp_ppl.observation.track_heading`."""
        return track_heading(position, observation)

    # -------------------------------------------------------- rendering

    def world_markers(self, markers_mm, position, observation):
        """Zero-root markers (15, 3) mm turned by the heading and put at the root
        position: world mm (15, 3)."""
        return place_markers(markers_mm, self.root_position(position, observation), self.heading(position, observation))

    def pixels(self, world, scale):
        """Pixels (..., M, 2) of world points (..., M, 3) at ``scale`` (...,) px/mm."""
        world = midpoint_markers(world, self.midpoints)
        s = jnp.asarray(scale, world.dtype)[..., None]
        return jnp.stack([self.cx + s * world[..., 0], self.cy - s * world[..., 1]], -1)

    def render(self, markers_mm, position=None, observation=None):
        """Pixels (M, 2) of the hypothesis; without a position and
        observation, the markers are world points at the default scale."""
        if position is None or observation is None:
            return self.pixels(markers_mm, self.default_scale)
        return self.pixels(self.world_markers(markers_mm, position, observation), self.scale(position, observation))

    def log_likelihood(self, markers_mm, observation, position=None):
        """The log-likelihood of ``observation`` given zero-root markers (15, 3) mm
        rendered with ``position``; a :class:`ValueError` without a position."""
        if position is None:
            raise ValueError("WeakPerspective.log_likelihood needs the position's root, scale and heading")
        uv = self.render(markers_mm, position, observation)
        return pixel_log_likelihood(uv, jnp.ones(uv.shape[:-1], bool), observation, self.sigma_px, self.truncate_px)


jax.tree_util.register_dataclass(
    WeakPerspective, data_fields=["cx", "cy", "sigma_px"],
    meta_fields=["truncate_px", "dims", "midpoints", "root_sd_mm", "log_scale_sd", "heading_sd", "default_scale"])
