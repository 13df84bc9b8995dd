"""A pinhole camera in the OpenCV convention, looking at the mocap world.

The world frame is the mocap frame (millimetres, y up, floor y = 0; see
docs/skeletons.md).  A world point ``X_w`` (mm) is, in the camera frame,

    X_c = R · X_w + t                      (mm; x right, y down, z forward)

and its pixel is

    u = fx · X_c / Z_c + cx,   v = fy · Y_c / Z_c + cy

with ``u`` to the right and ``v`` *down* the image, as images are stored.  A
point at or behind the camera (``Z_c <= 0``) has no image: its pixel is NaN
(both coordinates).  No lens distortion.

:class:`Camera` is a frozen dataclass (and a JAX PyTree, so a model holding
one can be passed into jitted functions); :func:`load_camera` /
:func:`save_camera` read and write the JSON ``{"fx", "fy", "cx", "cy", "R",
"t", "width", "height"}`` (docs/keypoints.md).  :func:`project` is NumPy,
:func:`project_jax` the same in ``jax.numpy`` (traceable, differentiable where
``Z_c > 0``).
"""

from __future__ import annotations

import json
import math
import numbers
import os
from collections.abc import Callable
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from .errors import ParseError
from .files import atomic_write, dumps_json, read_json

#: Largest ``|RᵀR − I|`` entry accepted for a rotation (entries written with six
#: decimals pass), and largest ``|det R − 1|``.
ROTATION_TOLERANCE = 1e-5

CAMERA_KEYS = ("fx", "fy", "cx", "cy", "R", "t", "width", "height")


def _is_number(x) -> bool:
    return isinstance(x, numbers.Real) and not isinstance(x, bool)


def _validated(values: dict, fail: Callable[[str, str], Exception]) -> dict:
    """``values`` checked and converted (floats, float64 arrays, ints); a bad
    one raises ``fail(key, what was expected)``."""
    out = {}
    for key in ("fx", "fy", "cx", "cy"):
        x = values[key]
        if isinstance(x, np.ndarray) and x.shape == ():
            x = x.item()
        if not _is_number(x) or not math.isfinite(x):
            raise fail(key, f"expected a finite number, got {_short(x)}")
        if key in ("fx", "fy") and x <= 0:
            raise fail(key, f"expected a focal length > 0 (pixels), got {_short(x)}")
        out[key] = float(x)
    for key in ("width", "height"):
        x = values[key]
        if isinstance(x, np.integer):
            x = int(x)
        if not isinstance(x, numbers.Integral) or isinstance(x, bool) or x <= 0:
            raise fail(key, f"expected an integer > 0 (pixels), got {_short(x)}")
        out[key] = int(x)
    for key, shape in (("R", (3, 3)), ("t", (3,))):
        x = values[key]
        try:
            a = np.array(x, dtype=np.float64)
        except (TypeError, ValueError):
            raise fail(key, f"expected {_shape_text(shape)} of numbers, got {_short(x)}") from None
        if a.shape != shape or _has_bool(x):
            raise fail(key, f"expected {_shape_text(shape)} of numbers, got {_short(x)}")
        if not np.all(np.isfinite(a)):
            raise fail(key, "expected finite numbers, got a non-finite one")
        a.setflags(write=False)
        out[key] = a
    R = out["R"]
    off = float(np.max(np.abs(R.T @ R - np.eye(3))))
    if off > ROTATION_TOLERANCE:
        raise fail("R", f"not a rotation: its rows are not orthonormal (max |RᵀR − I| = {off:.3g}, "
                        f"tolerance {ROTATION_TOLERANCE:g})")
    det = float(np.linalg.det(R))
    if abs(det - 1.0) > ROTATION_TOLERANCE:
        raise fail("R", f"not a rotation: det R = {det:.6g}, expected +1 (a reflection?)")
    return out


def _has_bool(x) -> bool:
    if isinstance(x, bool):
        return True
    if isinstance(x, (list, tuple)):
        return any(_has_bool(v) for v in x)
    return isinstance(x, np.ndarray) and x.dtype.kind == "b"


def _shape_text(shape) -> str:
    return "a 3×3 list of lists" if shape == (3, 3) else "a list of 3"


def _short(x) -> str:
    if isinstance(x, np.ndarray):
        return f"an array of shape {x.shape}"
    try:
        text = json.dumps(x)
    except (TypeError, ValueError):
        text = repr(x)
    return text if len(text) <= 60 else text[:57] + "..."


@dataclass(frozen=True, eq=False)
class Camera:
    """A pinhole camera: focal lengths ``fx``, ``fy`` and principal point
    ``cx``, ``cy`` in pixels, world-to-camera rotation ``R`` (3, 3) and
    translation ``t`` (3,) in mm (``X_c = R X_w + t``), image ``width`` ×
    ``height`` pixels.  The values are checked (a :class:`ValueError` names a
    bad one); ``R`` must be a rotation (:data:`ROTATION_TOLERANCE`)."""

    fx: float
    fy: float
    cx: float
    cy: float
    R: np.ndarray
    t: np.ndarray
    width: int
    height: int

    def __post_init__(self):
        def fail(key, what):
            return ValueError(f"Camera {key}: {what}")

        for key, value in _validated({k: getattr(self, k) for k in CAMERA_KEYS}, fail).items():
            object.__setattr__(self, key, value)

    def __eq__(self, other) -> bool:
        if not isinstance(other, Camera):
            return NotImplemented
        return all(np.array_equal(getattr(self, k), getattr(other, k)) for k in CAMERA_KEYS)

    __hash__ = None  # holds arrays

    @property
    def center_mm(self) -> np.ndarray:
        """The camera centre in the world, ``−Rᵀ t`` (mm)."""
        return -self.R.T @ self.t

    @property
    def K(self) -> np.ndarray:
        """The 3×3 intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def to_json(self) -> dict:
        """The camera as JSON ``{fx, fy, cx, cy, R, t, width, height}`` (``R`` and
        ``t`` as nested lists), the form :func:`load_camera` reads."""
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy, "R": self.R.tolist(),
                "t": self.t.tolist(), "width": self.width, "height": self.height}

    @classmethod
    def looking_at(cls, eye_mm, target_mm, up=(0.0, 1.0, 0.0), *, fx: float, fy: float | None = None,
                   width: int, height: int) -> Camera:
        """A camera at ``eye_mm`` looking at ``target_mm`` (world, mm), with
        ``up`` (default the world's y) pointing up the image, focal lengths
        ``fx`` and ``fy`` (default ``fx``) and the principal point at the
        image centre ``(width / 2, height / 2)``.  ``target_mm`` projects to
        the principal point.  E.g. 4 m to the side of a subject walking along
        z: ``Camera.looking_at(pelvis + (4000, 0, 0), pelvis, fx=1000,
        width=1000, height=1000)``."""
        eye = np.asarray(eye_mm, dtype=np.float64)
        target = np.asarray(target_mm, dtype=np.float64)
        up = np.asarray(up, dtype=np.float64)
        if eye.shape != (3,) or target.shape != (3,) or up.shape != (3,):
            raise ValueError("looking_at: eye_mm, target_mm and up must be 3 numbers each")
        forward = target - eye
        if not np.linalg.norm(forward) > 0:
            raise ValueError("looking_at: eye_mm and target_mm are the same point")
        forward /= np.linalg.norm(forward)
        right = np.cross(forward, up)
        if not np.linalg.norm(right) > 1e-9 * max(np.linalg.norm(up), 1e-300):
            raise ValueError("looking_at: up is parallel to the viewing direction (or zero)")
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)  # z × x = y: the image's y, pointing down
        R = np.stack([right, down, forward]) + 0.0  # + 0.0: no negative zeros
        return cls(fx=fx, fy=fx if fy is None else fy, cx=width / 2.0, cy=height / 2.0, R=R, t=-R @ eye + 0.0,
                   width=width, height=height)


def _flatten(cam: Camera):
    return (cam.fx, cam.fy, cam.cx, cam.cy, cam.R, cam.t), (cam.width, cam.height)


def _unflatten(aux, children) -> Camera:
    cam = object.__new__(Camera)  # no checks: the leaves may be tracers
    for key, value in zip(("fx", "fy", "cx", "cy", "R", "t"), children):
        object.__setattr__(cam, key, value)
    object.__setattr__(cam, "width", aux[0])
    object.__setattr__(cam, "height", aux[1])
    return cam


jax.tree_util.register_pytree_node(Camera, _flatten, _unflatten)


# ---------------------------------------------------------------- files


def load_camera(path: str | os.PathLike) -> Camera:
    """A :class:`Camera` from a JSON object ``{"fx", "fy", "cx", "cy", "R",
    "t", "width", "height"}`` (R a list of 3 rows, t in mm).  A missing or
    unknown key, a non-finite number, a focal length or size <= 0, an R that
    is not 3×3 or not a rotation: one-line :class:`ParseError` naming the file
    and the key."""
    path = os.fspath(path)
    obj = read_json(path, f"a camera JSON object with {', '.join(CAMERA_KEYS)}")
    if not isinstance(obj, dict):
        raise ParseError(path, None, f"expected a camera JSON object with {', '.join(CAMERA_KEYS)}")
    for key in CAMERA_KEYS:
        if key not in obj:
            raise ParseError(path, None, f"missing key {key!r} (a camera has {', '.join(CAMERA_KEYS)})")
    unknown = [k for k in obj if k not in CAMERA_KEYS]
    if unknown:
        raise ParseError(path, None, f"unknown key {unknown[0]!r} (a camera has {', '.join(CAMERA_KEYS)})")

    def fail(key, what):
        return ParseError(path, None, f"{key}: {what}")

    return Camera(**_validated(obj, fail))


def save_camera(path: str | os.PathLike, cam: Camera) -> None:
    """Write ``cam`` as camera JSON (atomically; full float precision)."""
    obj = cam.to_json()
    dumps_json(obj, path)  # a non-finite number is an error naming the file
    lines = [f" {json.dumps(k)}: {json.dumps(v)}" for k, v in obj.items()]
    text = "{\n" + ",\n".join(lines) + "\n}\n"
    with atomic_write(path, "w") as fh:
        fh.write(text)


# ---------------------------------------------------------------- projection


def depth(cam: Camera, points_mm) -> np.ndarray:
    """``Z_c`` (mm, along the viewing direction) of world points ``(..., 3)`` -> ``(...)``."""
    points = np.asarray(points_mm, dtype=np.float64)
    return points @ cam.R[2] + cam.t[2]


def project(cam: Camera, points_mm) -> np.ndarray:
    """Pixels ``(..., 2)`` of world points ``(..., 3)`` in mm (NumPy); NaN for
    a point with ``Z_c <= 0`` (at or behind the camera) or a NaN point."""
    points = np.asarray(points_mm, dtype=np.float64)
    if points.shape[-1:] != (3,):
        raise ValueError(f"project: expected points (..., 3), got shape {points.shape}")
    Xc = points @ cam.R.T + cam.t
    Z = Xc[..., 2]
    front = Z > 0
    safe = np.where(front, Z, 1.0)
    uv = np.stack([cam.fx * Xc[..., 0] / safe + cam.cx, cam.fy * Xc[..., 1] / safe + cam.cy], axis=-1)
    return np.where(front[..., None], uv, np.nan)


def project_jax(cam: Camera, points_mm):
    """:func:`project` in ``jax.numpy``: traceable (``jit``, ``vmap``, ``grad``;
    the gradient is finite everywhere, zero behind the camera)."""
    points = jnp.asarray(points_mm)
    R, t = jnp.asarray(cam.R, points.dtype), jnp.asarray(cam.t, points.dtype)
    Xc = points @ R.T + t
    Z = Xc[..., 2]
    front = Z > 0
    safe = jnp.where(front, Z, 1.0)
    uv = jnp.stack([cam.fx * Xc[..., 0] / safe + cam.cx, cam.fy * Xc[..., 1] / safe + cam.cy], axis=-1)
    return jnp.where(front[..., None], uv, jnp.nan)


def in_image(cam: Camera, uv) -> np.ndarray:
    """Whether pixels ``(..., 2)`` lie inside the image, ``0 <= u < width``
    and ``0 <= v < height`` (False for NaN)."""
    uv = np.asarray(uv, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        return (uv[..., 0] >= 0) & (uv[..., 0] < cam.width) & (uv[..., 1] >= 0) & (uv[..., 1] < cam.height)
