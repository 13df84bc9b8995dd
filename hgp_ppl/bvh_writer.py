"""Writing the library's motions as Biovision BVH files (NumPy, float64).

:func:`write_bvh` writes an ASF skeleton and its channel vectors (what
:class:`~hgp_ppl.data.Trial` and :mod:`hgp_ppl.kinematics` use, with the AMC
root values or a world root position and rotation); :func:`write_bvh_poses`
writes 50-D pose vectors placed at a root position and heading (an estimated
motion); :func:`write_trial_bvh` writes a loaded trial.

What the file holds (docs/skeletons.md, "Writing BVH"):

* one BVH joint per ASF bone, named as the bone, below a ``ROOT`` named
  ``root``; a joint sits at its bone's *start* (where the parent bone ends), so
  its ``OFFSET`` is the parent bone's ``direction × length``, and the root's
  children have ``OFFSET 0 0 0``.  A bone without children ends in an
  ``End Site`` at its own ``direction × length``;
* lengths in **millimetres** (BVH has no unit field and no comment syntax:
  importers need a scale of 0.001 for metres); y up, as in the mocap frame;
* channels in CMU's BVH order: ``Xposition Yposition Zposition Zrotation
  Yrotation Xrotation`` for the root (its world position, ``OFFSET 0 0 0``)
  and ``Zrotation Yrotation Xrotation`` for every other joint, with or without
  ASF dofs (zeros where it has none), in degrees;
* ``Frame Time: 1/fps``.

The joint rotations: in the Acclaim convention a bone's world rotation is
``R_b = R_p · C_b · M_b · C_bᵀ`` with its ASF axis rotation ``C_b`` and its
AMC rotation ``M_b``; the ASF ``direction`` is given in the world frame of the
rest pose.  The BVH joint's local rotation is therefore ``C_b · M_b · C_bᵀ``
(and the root's ``C_r · M_r · C_rᵀ``), the identity in the rest pose: all
channels zero is the ASF rest pose.  It is written as the Euler angles
``(z, y, x)`` with ``Rz(z)·Ry(y)·Rx(x)`` equal to it, each frame's angles
chosen (among the two Euler solutions and their 360° turns) nearest the
previous frame's, so that curves do not jump by 360° between frames.
"""

from __future__ import annotations

import math
import os
import re
from pathlib import Path

import numpy as np

from .acclaim import Skeleton
from .errors import DataError
from .files import atomic_write, check_output

#: Channels of the ROOT and of every other joint, in file order (CMU's BVH order).
ROOT_CHANNELS = ("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation")
JOINT_CHANNELS = ("Zrotation", "Yrotation", "Xrotation")
#: Name of the BVH ROOT (the ASF's own name for it).
ROOT_NAME = "root"
#: CMU's AMC frame rate.
CMU_FPS = 120.0

_NAME = re.compile(r"[^\s{}]+\Z")
_AXES = "xyz"


# ---------------------------------------------------------------- rotations


def _elementary(axis: int, angles: np.ndarray) -> np.ndarray:
    """(..., 3, 3) right-handed rotations about ``axis`` (0, 1, 2) by ``angles`` (radians)."""
    c, s = np.cos(angles), np.sin(angles)
    i, j = (axis + 1) % 3, (axis + 2) % 3
    R = np.zeros(np.shape(angles) + (3, 3))
    R[..., axis, axis] = 1.0
    R[..., i, i], R[..., i, j], R[..., j, i], R[..., j, j] = c, -s, s, c
    return R


def _euler(angles, order: str) -> np.ndarray:
    """Rotation of Euler ``angles`` (x, y, z) in radians applied in ``order``
    ("XYZ": about x first, so R = Rz·Ry·Rx), as an ASF ``axis`` line means."""
    R = np.eye(3)
    for axis in order.lower():
        k = _AXES.index(axis)
        R = _elementary(k, float(angles[k])) @ R
    return R


def _applied(values: np.ndarray, axes: list[int]) -> np.ndarray:
    """(F, 3, 3): rotations about ``axes`` by the columns of ``values`` (F, n),
    radians, the first column applied first (M = S_{n-1} ··· S_0)."""
    M = np.broadcast_to(np.eye(3), (values.shape[0], 3, 3))
    for col, axis in enumerate(axes):
        M = _elementary(axis, values[:, col]) @ M
    return M


def euler_zyx(R: np.ndarray, previous: np.ndarray | None = None) -> np.ndarray:
    """Angles (..., 3) = (z, y, x) in radians with ``Rz(z)·Ry(y)·Rx(x) = R`` for
    rotation matrices ``R`` (..., 3, 3).  With ``previous`` (same shape as the
    result), each triple is the one of the two Euler solutions, turned by whole
    turns, nearest ``previous``; without it ``y`` is in [-90°, 90°]."""
    R = np.asarray(R, dtype=np.float64)
    cy = np.hypot(R[..., 0, 0], R[..., 1, 0])
    y = np.arctan2(-R[..., 2, 0], cy)
    locked = cy < 1e-12  # y = ±90°: only z - x (or z + x) is defined; take x = 0
    z = np.where(locked, np.arctan2(-R[..., 0, 1], R[..., 1, 1]), np.arctan2(R[..., 1, 0], R[..., 0, 0]))
    x = np.where(locked, 0.0, np.arctan2(R[..., 2, 1], R[..., 2, 2]))
    first = np.stack([z, y, x], axis=-1)
    if previous is None:
        return first
    second = np.stack([z + np.pi, np.pi - y, x + np.pi], axis=-1)
    best, best_cost = None, None
    for candidate in (first, second):
        near = candidate + 2 * np.pi * np.round((previous - candidate) / (2 * np.pi))
        cost = np.abs(near - previous).sum(axis=-1)
        if best is None:
            best, best_cost = near, cost
        else:
            pick = cost < best_cost
            best = np.where(pick[..., None], near, best)
    return best


# ---------------------------------------------------------------- checks


def _array(value, name: str, shape: tuple, path) -> np.ndarray:
    """``value`` as a finite float64 array of ``shape`` (None: any length there)."""
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise DataError(f"{os.fspath(path)}: not written: {name} must be an array of numbers, "
                        f"got {type(value).__name__}") from None
    want = "(" + ", ".join("frames" if n is None else str(n) for n in shape) + ("," if len(shape) == 1 else "") + ")"
    if a.ndim != len(shape) or any(n is not None and m != n for m, n in zip(a.shape, shape)):
        raise DataError(f"{os.fspath(path)}: not written: {name} must have shape {want}, got {a.shape}")
    bad = ~np.isfinite(a)
    if bad.any():
        where = tuple(int(i) for i in np.argwhere(bad)[0])
        raise DataError(f"{os.fspath(path)}: not written: {name} holds a non-finite value "
                        f"({a[where]}) at index {where}")
    return a


def _check_rotations(R: np.ndarray, path) -> None:
    err_orth = np.abs(np.einsum("fji,fjk->fik", R, R) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(R)
    bad = (err_orth > 1e-6) | (det < 0)
    if bad.any():
        f = int(np.argmax(bad))
        raise DataError(f"{os.fspath(path)}: not written: root_rotations[{f}] is not a rotation matrix "
                        f"(|RᵀR − I| = {err_orth[f]:.3g}, det = {det[f]:.3g})")


def _frame_time(fps, path) -> float:
    try:
        value = float(fps)
    except (TypeError, ValueError):
        raise DataError(f"{os.fspath(path)}: not written: fps must be a number, got {fps!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise DataError(f"{os.fspath(path)}: not written: fps must be a positive finite number, got {fps!r}")
    return 1.0 / value


# ---------------------------------------------------------------- motion


def _root_transform(skeleton: Skeleton, root: np.ndarray, deg: float) -> tuple[np.ndarray, np.ndarray]:
    """World positions (F, 3) mm and rotations (F, 3, 3) of the root from AMC
    root values (F, len(root_order)), as :func:`hgp_ppl.kinematics.joint_positions`."""
    order = skeleton.root_order
    position = np.broadcast_to(np.asarray(skeleton.root_position, dtype=np.float64) * skeleton.mm_per_unit,
                               (root.shape[0], 3)).copy()
    for k, t in enumerate(("tx", "ty", "tz")):
        if t in order:
            position[:, k] += root[:, order.index(t)] * skeleton.mm_per_unit
    rot = [i for i, c in enumerate(order) if c.startswith("r")]
    M = _applied(root[:, rot] * deg, [_AXES.index(order[i][1]) for i in rot])
    C = _euler(np.asarray(skeleton.root_orientation) * deg, skeleton.root_axis_order)
    return position, C @ M @ C.T


def _local_rotations(skeleton: Skeleton, channels: np.ndarray, deg: float) -> np.ndarray:
    """(F, B, 3, 3): every bone's ``C_b · M_b · C_bᵀ`` from channel vectors (F, C)."""
    F = channels.shape[0]
    out = np.empty((F, len(skeleton.bones), 3, 3))
    col = 0
    for b, bone in enumerate(skeleton.bones):
        n = len(bone.dofs)
        M = _applied(channels[:, col:col + n] * deg, [_AXES.index(d[1]) for d in bone.dofs])
        col += n
        C = _euler(np.asarray(bone.axis) * deg, bone.axis_order)
        out[:, b] = C @ M @ C.T
    return out


def _continuous_angles(R: np.ndarray) -> np.ndarray:
    """(F, J, 3) ZYX degrees of rotations (F, J, 3, 3), continuous over frames."""
    out = np.empty(R.shape[:2] + (3,))
    prev = None
    for f in range(R.shape[0]):
        prev = euler_zyx(R[f], prev)
        out[f] = prev
    return np.rad2deg(out)


# ---------------------------------------------------------------- text


def _fmt(values: np.ndarray, decimals: int) -> str:
    rounded = np.round(np.asarray(values, dtype=np.float64), decimals) + 0.0  # + 0.0: no "-0.000000"
    return " ".join(f"{v:.{decimals}f}" for v in rounded)


def _hierarchy(skeleton: Skeleton, decimals: int) -> list[str]:
    mm = skeleton.mm_per_unit
    vector = {b.name: np.asarray(b.direction, dtype=np.float64) * b.length * mm for b in skeleton.bones}
    children: dict[str, list[str]] = {ROOT_NAME: []}
    for b in skeleton.bones:
        children.setdefault(b.parent, []).append(b.name)
    zero = np.zeros(3)
    lines = ["HIERARCHY"]

    def joint(name: str, parent: str | None, depth: int) -> None:
        pad = "\t" * depth
        if parent is None:
            lines.append(f"ROOT {name}")
            offset, chans = zero, ROOT_CHANNELS
        else:
            lines.append(f"{pad}JOINT {name}")
            offset, chans = (zero if parent == ROOT_NAME else vector[parent]), JOINT_CHANNELS
        lines.append(f"{pad}{{")
        lines.append(f"{pad}\tOFFSET {_fmt(offset, decimals)}")
        lines.append(f"{pad}\tCHANNELS {len(chans)} {' '.join(chans)}")
        kids = children.get(name, [])
        for kid in kids:
            joint(kid, name, depth + 1)
        if not kids:
            end = vector[name] if parent is not None else zero
            lines.append(f"{pad}\tEnd Site")
            lines.append(f"{pad}\t{{")
            lines.append(f"{pad}\t\tOFFSET {_fmt(end, decimals)}")
            lines.append(f"{pad}\t}}")
        lines.append(f"{pad}}}")

    joint(ROOT_NAME, None, 0)
    return lines


def joint_order(skeleton: Skeleton) -> tuple[str, ...]:
    """The BVH joints in file order (depth first, children in skeleton order),
    ``"root"`` first; End Sites not included."""
    children: dict[str, list[str]] = {}
    for b in skeleton.bones:
        children.setdefault(b.parent, []).append(b.name)
    out: list[str] = []

    def walk(name):
        out.append(name)
        for kid in children.get(name, []):
            walk(kid)

    walk(ROOT_NAME)
    return tuple(out)


# ---------------------------------------------------------------- public


def bvh_text(skeleton: Skeleton, channels, root=None, *, root_positions_mm=None, root_rotations=None,
             fps: float = CMU_FPS, decimals: int = 6, path: str | os.PathLike = "<bvh>") -> str:
    """The BVH file :func:`write_bvh` writes, as text (``path`` only names it
    in error messages)."""
    names = (ROOT_NAME,) + skeleton.bone_names
    for name in names:
        if not _NAME.match(name):
            raise DataError(f"{os.fspath(path)}: not written: bone name {name!r} cannot be a BVH joint name")
    if not (isinstance(decimals, int) and 3 <= decimals <= 12):
        raise DataError(f"{os.fspath(path)}: not written: decimals must be a whole number in 3..12, got {decimals!r}")
    frame_time = _frame_time(fps, path)
    n_channels = sum(len(b.dofs) for b in skeleton.bones)
    ch = _array(channels, "channels", (None, n_channels), path)
    F = ch.shape[0]
    if F == 0:
        raise DataError(f"{os.fspath(path)}: not written: no frames (channels has shape {ch.shape})")
    deg = math.pi / 180.0 if skeleton.angle_unit == "deg" else 1.0
    if root is not None:
        if root_positions_mm is not None or root_rotations is not None:
            raise DataError(f"{os.fspath(path)}: not written: give either root (AMC root values) or "
                            "root_positions_mm / root_rotations, not both")
        r = _array(root, "root", (F, len(skeleton.root_order)), path)
        position, R_root = _root_transform(skeleton, r, deg)
    else:
        if root_positions_mm is None:
            position = np.broadcast_to(np.asarray(skeleton.root_position, dtype=np.float64)
                                       * skeleton.mm_per_unit, (F, 3))
        else:
            position = _array(root_positions_mm, "root_positions_mm", (F, 3), path)
        if root_rotations is None:
            R_root = np.broadcast_to(np.eye(3), (F, 3, 3))
        else:
            R_root = _array(root_rotations, "root_rotations", (F, 3, 3), path)
            _check_rotations(R_root, path)
    local = _local_rotations(skeleton, ch, deg)
    order = joint_order(skeleton)
    index = {n: i for i, n in enumerate(skeleton.bone_names)}
    R = np.concatenate([R_root[:, None], local[:, [index[n] for n in order[1:]]]], axis=1)
    angles = _continuous_angles(R)  # (F, J, 3) z, y, x degrees
    motion = np.concatenate([position, angles.reshape(F, -1)], axis=1)
    lines = _hierarchy(skeleton, decimals)
    lines += ["MOTION", f"Frames: {F}", f"Frame Time: {frame_time:.10g}"]
    lines += [_fmt(row, decimals) for row in motion]
    return "\n".join(lines) + "\n"


def write_bvh(path: str | os.PathLike, skeleton: Skeleton, channels, root=None, *,
              root_positions_mm=None, root_rotations=None, fps: float = CMU_FPS, decimals: int = 6,
              inputs=(), what: str | None = None, make_parents: bool = False) -> Path:
    """Write ``skeleton`` and its motion to the BVH file ``path``, atomically.

    ``channels`` (frames, C): kinematics channel vectors of ``skeleton``
    (``Trial.channels``, ``build(skeleton).channel_names``), in its angle unit.
    The root is either ``root`` (frames, len(root_order)): AMC root values in
    the ASF root order and units (``Trial.root``), or ``root_positions_mm``
    (frames, 3): world positions of the root in mm (default: the ASF root
    ``position``) and ``root_rotations`` (frames, 3, 3): its world rotations
    (default: none).  ``fps``: frames per second (``Frame Time: 1/fps``;
    default 120, CMU's AMC rate).  ``decimals``: digits after the point of
    every number written (mm and degrees).

    ``path`` is checked first (:func:`hgp_ppl.files.check_output`, ``inputs``
    and ``what`` as there).  Bad shapes, non-finite values or an unwritable
    path raise a one-line :class:`~hgp_ppl.errors.DataError`; nothing is
    written then.  Returns the path written.
    """
    target = check_output(path, inputs=inputs, what=what, make_parents=make_parents)
    text = bvh_text(skeleton, channels, root, root_positions_mm=root_positions_mm,
                    root_rotations=root_rotations, fps=fps, decimals=decimals, path=path)
    try:
        with atomic_write(path, "w", make_parents=make_parents, newline="\n") as fh:
            fh.write(text)
    except OSError as err:
        label = f"{what} {os.fspath(path)}" if what else os.fspath(path)
        raise DataError(f"{label}: cannot write it ({err.strerror or err})") from None
    return target


def heading_rotations(headings) -> np.ndarray:
    """(F, 3, 3) right-handed rotations by ``headings`` (F,) radians about the
    world +y axis (up): heading h turns +z towards +x, (sin h, 0, cos h)."""
    return _elementary(1, np.asarray(headings, dtype=np.float64))


def _skeleton_and_layout(source, layout):
    from .pose import pose_layout

    if isinstance(source, Skeleton):
        skeleton = source
    elif isinstance(source, tuple) and len(source) == 2 and isinstance(source[0], Skeleton):
        skeleton, layout = source[0], layout or source[1]
    else:
        try:
            skeleton = source.skeleton
        except AttributeError:
            raise DataError(f"write_bvh_poses: expected a model, a Skeleton or (Skeleton, PoseLayout), "
                            f"got {type(source).__name__}") from None
        if layout is None:
            layout = getattr(source, "layout", None)
    return skeleton, (layout if layout is not None else pose_layout(skeleton))


def write_bvh_poses(path: str | os.PathLike, model, poses, root_positions_mm=None, headings=None, *,
                    fps: float, decimals: int = 6, inputs=(), what: str | None = None,
                    make_parents: bool = False, layout=None) -> Path:
    """Write pose vectors (frames, 50) placed in the world as a BVH file.

    ``model``: an :class:`~hgp_ppl.model.HGPLVM` (or anything with a
    ``skeleton``, such as a Trial), a Skeleton, or ``(Skeleton, PoseLayout)``;
    the pose layout is the model's, else ``layout``, else
    ``pose_layout(skeleton)``.  Channels the pose lacks (fingers, thumbs) are
    zero.  ``root_positions_mm`` (frames, 3): the root's world position in mm
    (default the ASF root ``position``); ``headings`` (frames,): radians about
    the world +y axis (:func:`heading_rotations`; default 0).  A frame's
    markers are then ``root_position + Ry(heading) · (m − root_offset)`` where
    ``m`` are the zero-root markers of :func:`hgp_ppl.kinematics.markers` and
    ``root_offset`` the ASF root position.  ``fps`` (required): frames per
    second.  Errors and the rest as :func:`write_bvh`.
    """
    check_output(path, inputs=inputs, what=what, make_parents=make_parents)
    skeleton, layout = _skeleton_and_layout(model, layout)
    p = _array(poses, "poses", (None, layout.dim), path)
    channels = np.zeros((p.shape[0], layout.num_kinematic_channels))
    channels[:, np.asarray(layout.kinematic_index)] = p
    rotations = None
    if headings is not None:
        rotations = heading_rotations(_array(headings, "headings", (p.shape[0],), path))
    return write_bvh(path, skeleton, channels, root_positions_mm=root_positions_mm, root_rotations=rotations,
                     fps=fps, decimals=decimals, inputs=inputs, what=what, make_parents=make_parents)


def write_trial_bvh(path: str | os.PathLike, trial, *, amc_fps: float = CMU_FPS, **kwargs) -> Path:
    """Write a :class:`~hgp_ppl.data.Trial` (its channels and recorded root) as
    a BVH file.  The frame rate is ``amc_fps`` (120 for CMU) divided by the step
    between its AMC frame numbers (an excerpt of every 4th frame is written at
    30 fps); unevenly spaced frames are a DataError.  ``kwargs`` as :func:`write_bvh`."""
    numbers = np.asarray(trial.frame_numbers)
    steps = np.unique(np.diff(numbers))
    if len(steps) > 1:
        raise DataError(f"{os.fspath(path)}: not written: trial {trial.name} has unevenly spaced frames "
                        f"(steps {', '.join(map(str, steps[:4]))}); a BVH file has one frame time")
    step = int(steps[0]) if len(steps) else 1
    fps = 1.0 / (_frame_time(amc_fps, path) * step)
    return write_bvh(path, trial.skeleton, trial.channels, trial.root, fps=fps, **kwargs)
