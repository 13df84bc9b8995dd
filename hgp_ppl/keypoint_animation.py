"""Figures of a 3D estimate from 2D keypoints: one frame (PNG) or the sequence
(animated GIF), matplotlib with the Agg backend.

Each frame has two panels:

* "image": the detected keypoints (dots, only those observed) and the
  estimate projected into the image (a stick figure), in pixels with ``v``
  down the image as images are stored;
* "side view": what the camera cannot see, the depth.  The horizontal axis is
  the position along the camera's optical axis laid flat on the floor,
  ``X · d`` (mm) with ``d`` the unit vector of ``view_axis`` with its ``y``
  part set to 0 (the world is y up); the vertical axis is the height ``y``
  (mm).  The estimate is drawn, and the ground truth (grey, dashed) if given.

Both panels keep the same limits over the whole sequence, so the animation does
not jump.  The 15 markers are those of :data:`hgp_ppl.kinematics.MARKER_NAMES`,
in that order.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

from .files import atomic_write, check_output
from .kinematics import MARKER_NAMES
from .plots import save_figure

#: The stick figure's bones, as pairs of marker names.
EDGE_NAMES: tuple[tuple[str, str], ...] = (
    ("pelvis", "lhip"), ("pelvis", "rhip"),
    ("lhip", "lknee"), ("lknee", "lfoot"), ("rhip", "rknee"), ("rknee", "rfoot"),
    ("pelvis", "neck"), ("neck", "head"),
    ("neck", "lshoulder"), ("lshoulder", "lelbow"), ("lelbow", "lwrist"),
    ("neck", "rshoulder"), ("rshoulder", "relbow"), ("relbow", "rwrist"),
)

_missing = sorted({n for edge in EDGE_NAMES for n in edge} - set(MARKER_NAMES))
if _missing:
    raise RuntimeError(f"hgp_ppl.keypoint_animation: markers {_missing} of the stick figure are not in "
                      f"hgp_ppl.kinematics.MARKER_NAMES {MARKER_NAMES}")
#: The bones as (start, end) rows of a (15, ...) marker array.
EDGES: tuple[tuple[int, int], ...] = tuple((MARKER_NAMES.index(a), MARKER_NAMES.index(b)) for a, b in EDGE_NAMES)
N_MARKERS = len(MARKER_NAMES)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _array(name, x, shape, n_frames, dtype=np.float64):
    a = np.asarray(x, dtype=dtype)
    if a.shape != tuple(n_frames if s == "F" else s for s in shape):
        text = "(" + ", ".join(map(str, shape)) + ")"
        raise ValueError(f"{name}: expected {text} with F = {n_frames} frames, got {a.shape}")
    return a


def _checked(frames, keypoints_px, keypoints_mask, estimate_px, positions_mm, view_axis, image_size, truth_mm):
    """The arguments as NumPy arrays, shapes checked; ``view_axis`` becomes the
    horizontal unit vector ``d`` (3,)."""
    frames = [int(f) for f in frames]
    n = len(frames)
    if n == 0:
        raise ValueError("frames: expected at least one frame, got none")
    data = {
        "frames": frames,
        "keypoints_px": _array("keypoints_px", keypoints_px, ("F", N_MARKERS, 2), n),
        "keypoints_mask": _array("keypoints_mask", keypoints_mask, ("F", N_MARKERS), n, dtype=bool),
        "estimate_px": _array("estimate_px", estimate_px, ("F", N_MARKERS, 2), n),
        "positions_mm": _array("positions_mm", positions_mm, ("F", N_MARKERS, 3), n),
        "truth_mm": None if truth_mm is None else _array("truth_mm", truth_mm, ("F", N_MARKERS, 3), n),
    }
    axis = np.asarray(view_axis, dtype=np.float64)
    if axis.shape != (3,) or not np.all(np.isfinite(axis)):
        raise ValueError(f"view_axis: expected 3 finite numbers (the optical axis in the world), got {axis}")
    d = axis * np.array([1.0, 0.0, 1.0])
    if np.linalg.norm(d) < 1e-9 * max(np.linalg.norm(axis), 1e-300):
        raise ValueError(f"view_axis: the camera looks straight up or down ({axis}): no depth on the floor")
    data["d"] = d / np.linalg.norm(d)
    if image_size is not None:
        size = np.asarray(image_size, dtype=np.float64)
        if size.shape != (2,) or not np.all(size > 0):
            raise ValueError(f"image_size: expected (width, height) in pixels > 0, got {image_size!r}")
        image_size = (float(size[0]), float(size[1]))
    data["image_size"] = image_size
    return data


def _segments(points):
    """(E·3, k) rows: each bone's two points then NaN, for one Line2D."""
    out = np.full((3 * len(EDGES), points.shape[-1]), np.nan)
    out[0::3] = points[[a for a, _ in EDGES]]
    out[1::3] = points[[b for _, b in EDGES]]
    return out


def _limits(values, margin=0.1, fallback=(0.0, 1.0)):
    v = np.asarray(values, dtype=np.float64).ravel()
    v = v[np.isfinite(v)]
    if v.size == 0:
        return fallback
    lo, hi = float(v.min()), float(v.max())
    pad = max(margin * (hi - lo), 10.0)
    return lo - pad, hi + pad


def _square(xlim, ylim):
    """Both ranges widened about their centres to the larger span, so that an
    equal-aspect panel is square rather than a thin strip."""
    span = max(xlim[1] - xlim[0], ylim[1] - ylim[0])
    return tuple(((lo + hi - span) / 2, (lo + hi + span) / 2) for lo, hi in (xlim, ylim))


def _side(points, d):
    """(..., 15, 3) world points (mm) -> (..., 15, 2): depth X·d, height y."""
    return np.stack([points @ d, points[..., 1]], axis=-1)


def _draw(data):
    """The figure and a function ``update(i)`` drawing frame ``i`` into it."""
    plt = _plt()
    fig, (ax_img, ax_side) = plt.subplots(1, 2, figsize=(10, 5))
    observed = np.where(data["keypoints_mask"][..., None], data["keypoints_px"], np.nan)
    dots, = ax_img.plot([], [], "o", color="tab:green", ms=5, label="detected keypoints")
    proj, = ax_img.plot([], [], "-", color="tab:blue", lw=2, label="estimate, projected")
    if data["image_size"] is not None:
        width, height = data["image_size"]
        xlim, ylim = (0.0, width), (0.0, height)
    else:
        xlim = _limits(np.concatenate([observed[..., 0].ravel(), data["estimate_px"][..., 0].ravel()]))
        ylim = _limits(np.concatenate([observed[..., 1].ravel(), data["estimate_px"][..., 1].ravel()]))
    ax_img.set_xlim(*xlim)
    ax_img.set_ylim(ylim[1], ylim[0])  # v down the image
    ax_img.set_aspect("equal", adjustable="box")
    ax_img.set_xlabel("u (px)")
    ax_img.set_ylabel("v (px)")
    ax_img.set_title("image")
    ax_img.legend(loc="upper right", fontsize=8)

    side = _side(data["positions_mm"], data["d"])
    truth = None if data["truth_mm"] is None else _side(data["truth_mm"], data["d"])
    est, = ax_side.plot([], [], "-", color="tab:blue", lw=2, label="estimate")
    true_line = None
    if truth is not None:
        true_line, = ax_side.plot([], [], "--", color="grey", lw=1.5, label="ground truth")
    both = side if truth is None else np.concatenate([side, truth])
    side_x, side_y = _square(_limits(both[..., 0], fallback=(-1000.0, 1000.0)),
                             _limits(both[..., 1], fallback=(0.0, 2000.0)))
    ax_side.set_xlim(*side_x)
    ax_side.set_ylim(*side_y)
    ax_side.set_aspect("equal", adjustable="box")
    ax_side.set_xlabel("depth along the camera axis (mm)")
    ax_side.set_ylabel("height (mm)")
    ax_side.set_title("side view")
    ax_side.text(0.98, 0.02, "camera looks \u2192", transform=ax_side.transAxes, fontsize=8, color="0.4",
                 ha="right")
    ax_side.legend(loc="upper right", fontsize=8)
    title = fig.suptitle("")
    fig.tight_layout()

    def update(i):
        dots.set_data(observed[i, :, 0], observed[i, :, 1])
        proj.set_data(*_segments(data["estimate_px"][i]).T)
        est.set_data(*_segments(side[i]).T)
        artists = [dots, proj, est, title]
        if true_line is not None:
            true_line.set_data(*_segments(truth[i]).T)
            artists.append(true_line)
        title.set_text(f"frame {data['frames'][i]}")
        return artists

    return fig, update


def keypoint_figure(index, *, frames, keypoints_px, keypoints_mask, estimate_px, positions_mm,
                    view_axis, image_size=None, truth_mm=None):
    """The figure (matplotlib ``Figure``, two panels, see the module) of frame
    ``index`` (0 <= index < F) of the sequence.

    ``frames``: F frame numbers (shown as "frame N"); ``keypoints_px``
    (F, 15, 2) detected keypoints (px, NaN where missing); ``keypoints_mask``
    (F, 15) bool, True where observed; ``estimate_px`` (F, 15, 2) the
    estimate projected (px, may hold NaN); ``positions_mm`` (F, 15, 3) the
    estimated markers in the world (mm, y up); ``view_axis`` (3,) the camera's
    optical axis in the world (``camera.R[2]``); ``image_size`` (width, height)
    px, or None for limits from the data; ``truth_mm`` (F, 15, 3) or None.
    The caller closes the figure.
    """
    data = _checked(frames, keypoints_px, keypoints_mask, estimate_px, positions_mm, view_axis,
                    image_size, truth_mm)
    n = len(data["frames"])
    if isinstance(index, bool) or not isinstance(index, (int, np.integer)):
        raise TypeError(f"index: expected an integer, got {index!r}")
    if not 0 <= index < n:
        raise IndexError(f"index: {index} is out of range for {n} frames (expected 0 <= index < {n})")
    fig, update = _draw(data)
    update(int(index))
    return fig


def save_keypoint_frame(path, index, **kwargs) -> str:
    """Write :func:`keypoint_figure` ``(index, **kwargs)`` to ``path`` (PNG, or
    the format the suffix names), atomically; returns ``path``.  A missing
    folder raises :class:`~hgp_ppl.errors.DataError` before any drawing."""
    check_output(path)
    save_figure(keypoint_figure(index, **kwargs), path, dpi=100)
    return os.fspath(path)


def animate_keypoints(path, *, frames, keypoints_px, keypoints_mask, estimate_px, positions_mm,
                      view_axis, image_size=None, truth_mm=None, fps=10.0, progress=False) -> str:
    """Write the whole sequence to ``path`` as an animated GIF, one frame per
    entry of ``frames`` at ``fps`` frames per second (Pillow); returns ``path``.

    Arguments as for :func:`keypoint_figure`; ``progress``: False, True or a stage label (:mod:`hgp_ppl.progress`).
    The GIF is written atomically: an interrupted run leaves no partial file.
    A missing folder raises :class:`~hgp_ppl.errors.DataError` before any work.
    """
    check_output(path)
    data = _checked(frames, keypoints_px, keypoints_mask, estimate_px, positions_mm, view_axis,
                    image_size, truth_mm)
    fps = float(fps)
    if not np.isfinite(fps) or fps <= 0:
        raise ValueError(f"fps: expected a frame rate > 0, got {fps}")
    from matplotlib.animation import FuncAnimation, PillowWriter

    from .progress import Stage, stage_label

    plt = _plt()
    n = len(data["frames"])
    fig, update = _draw(data)
    enabled, label = stage_label(progress, f"write animation {Path(path).name}")
    bar = Stage(label, total=n, unit="frames", enabled=enabled)
    try:
        anim = FuncAnimation(fig, update, frames=n, blit=False, repeat=False)
        with tempfile.TemporaryDirectory() as tmp:
            gif = Path(tmp) / "animation.gif"
            anim.save(gif, writer=PillowWriter(fps=fps), dpi=80,
                      progress_callback=lambda i, total: bar.update(1))
            with atomic_write(path, "wb") as fh:
                fh.write(gif.read_bytes())
    finally:
        bar.close()
        plt.close(fig)
    return os.fspath(path)
