"""hgp_ppl.keypoint_animation: the two-panel frame figure, the PNG and the GIF,
on a hand-built stick figure (no data, no model)."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from hgp_ppl.errors import DataError
from hgp_ppl.keypoint_animation import EDGES, animate_keypoints, keypoint_figure, save_keypoint_frame
from hgp_ppl.kinematics import MARKER_NAMES

F = 4

# A standing figure (mm, y up), facing +z: (x, y, z) per marker.
STANDING = {
    "pelvis": (0, 950, 0), "lhip": (100, 900, 0), "rhip": (-100, 900, 0),
    "lknee": (110, 500, 20), "rknee": (-110, 500, 20), "lfoot": (120, 60, 0), "rfoot": (-120, 60, 0),
    "neck": (0, 1450, 0), "head": (0, 1650, 10), "lshoulder": (180, 1420, 0), "rshoulder": (-180, 1420, 0),
    "lelbow": (250, 1150, 30), "relbow": (-250, 1150, 30), "lwrist": (280, 900, 80), "rwrist": (-280, 900, 80),
}


def _project(points):
    """A camera 4 m away on -z looking along +z (x right, y up -> v down)."""
    z = points[..., 2] + 4000.0
    u = 1000.0 * points[..., 0] / z + 320.0
    v = -1000.0 * (points[..., 1] - 900.0) / z + 240.0
    return np.stack([u, v], axis=-1)


def _sequence(truth=False):
    base = np.array([STANDING[n] for n in MARKER_NAMES], dtype=float)
    positions = np.stack([base + [30.0 * i, 0.0, 50.0 * i] for i in range(F)])
    keypoints = _project(positions) + np.random.default_rng(0).normal(0, 2, (F, 15, 2))
    mask = np.ones((F, 15), bool)
    mask[1, 3] = False
    keypoints[1, 3] = np.nan
    estimate = _project(positions)
    estimate[2, 5] = np.nan
    kw = {"frames": [10 + i for i in range(F)], "keypoints_px": keypoints, "keypoints_mask": mask,
          "estimate_px": estimate, "positions_mm": positions, "view_axis": (0.0, 0.0, 1.0),
          "image_size": (640, 480)}
    if truth:
        kw["truth_mm"] = positions + 20.0
    return kw


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    import matplotlib.pyplot as plt

    plt.close("all")


def _line(ax, label):
    lines = [ln for ln in ax.get_lines() if ln.get_label() == label]
    assert len(lines) == 1, [ln.get_label() for ln in ax.get_lines()]
    return lines[0]


def _legend_texts(ax):
    legend = ax.get_legend()
    assert legend is not None
    return [t.get_text() for t in legend.get_texts()]


def test_edges_cover_the_skeleton():
    assert len(EDGES) == 14
    assert {i for e in EDGES for i in e} == set(range(15))


def test_animation_writes_an_animated_gif(tmp_path):
    out = animate_keypoints(tmp_path / "seq.gif", fps=5, **_sequence(truth=True))
    with Image.open(out) as im:
        assert im.format == "GIF"
        assert im.n_frames == F
        assert im.is_animated
        assert im.info.get("duration") == 200


def test_figure_axes_labels_legends_and_fixed_limits():
    kw = _sequence()
    fig = keypoint_figure(0, **kw)
    ax_img, ax_side = fig.axes
    assert (ax_img.get_xlabel(), ax_img.get_ylabel()) == ("u (px)", "v (px)")
    assert (ax_side.get_xlabel(), ax_side.get_ylabel()) == ("depth along the camera axis (mm)", "height (mm)")
    assert ax_img.get_ylim()[0] > ax_img.get_ylim()[1]
    assert ax_img.get_xlim() == (0.0, 640.0) and ax_img.get_ylim() == (480.0, 0.0)
    assert _legend_texts(ax_img) == ["detected keypoints", "estimate, projected"]
    assert _legend_texts(ax_side) == ["estimate"]
    assert fig._suptitle.get_text() == "frame 10"
    last = keypoint_figure(F - 1, **kw)
    assert last._suptitle.get_text() == f"frame {10 + F - 1}"
    assert last.axes[1].get_xlim() == ax_side.get_xlim()
    assert last.axes[1].get_ylim() == ax_side.get_ylim()
    # the limits hold every frame
    x0, x1 = ax_side.get_xlim()
    depth = kw["positions_mm"][..., 2]
    assert x0 < depth.min() and depth.max() < x1


def test_truth_in_the_side_view_legend_only_when_given():
    fig = keypoint_figure(1, **_sequence(truth=True))
    assert _legend_texts(fig.axes[1]) == ["estimate", "ground truth"]
    fig = keypoint_figure(1, **_sequence(truth=False))
    assert "ground truth" not in _legend_texts(fig.axes[1])


def test_image_limits_from_the_data_without_an_image_size():
    kw = _sequence()
    kw["image_size"] = None
    ax = keypoint_figure(0, **kw).axes[0]
    (x0, x1), (y1, y0) = ax.get_xlim(), ax.get_ylim()
    assert y1 > y0
    k = kw["keypoints_px"]
    assert x0 < np.nanmin(k[..., 0]) and np.nanmax(k[..., 0]) < x1
    assert y0 < np.nanmin(k[..., 1]) and np.nanmax(k[..., 1]) < y1


def test_observed_dots_are_only_the_masked_in_keypoints():
    kw = _sequence()
    dots = _line(keypoint_figure(1, **kw).axes[0], "detected keypoints")
    x = np.asarray(dots.get_xdata(), float)
    assert np.isnan(x[3])
    np.testing.assert_allclose(np.delete(x, 3), np.delete(kw["keypoints_px"][1, :, 0], 3))


@pytest.mark.parametrize("view_axis, column", [((1.0, 0.0, 0.0), 0), ((0.0, 0.3, -2.0), 2)])
def test_side_view_horizontal_is_depth_along_the_view_axis(view_axis, column):
    kw = _sequence()
    kw["view_axis"] = view_axis
    sign = 1.0 if column == 0 else -1.0  # the second axis looks along -z
    i = 2
    line = _line(keypoint_figure(i, **kw).axes[1], "estimate")
    x, y = np.asarray(line.get_xdata(), float), np.asarray(line.get_ydata(), float)
    p = kw["positions_mm"][i]
    starts, ends = [a for a, _ in EDGES], [b for _, b in EDGES]
    np.testing.assert_allclose(x[0::3], sign * p[starts, column])
    np.testing.assert_allclose(x[1::3], sign * p[ends, column])
    np.testing.assert_allclose(y[0::3], p[starts, 1])
    assert np.all(np.isnan(x[2::3]))


def test_save_frame_writes_a_png(tmp_path):
    out = save_keypoint_frame(tmp_path / "frame.png", 3, **_sequence(truth=True))
    with Image.open(out) as im:
        assert im.format == "PNG"
        assert im.size[0] > 100 and im.size[1] > 100


@pytest.mark.parametrize("name, bad", [
    ("keypoints_px", np.zeros((F, 15, 3))),
    ("keypoints_mask", np.ones((F, 14), bool)),
    ("estimate_px", np.zeros((F + 1, 15, 2))),
    ("positions_mm", np.zeros((F, 15, 2))),
    ("truth_mm", np.zeros((F, 15))),
])
def test_bad_shapes_name_the_argument(name, bad):
    kw = _sequence()
    kw[name] = bad
    with pytest.raises(ValueError, match=rf"^{name}: expected \(F, 15.*\) with F = {F} frames, got \("):
        keypoint_figure(0, **kw)


def test_shape_message_reads_expected_and_got():
    kw = _sequence()
    kw["estimate_px"] = np.zeros((F, 15, 3))
    with pytest.raises(ValueError) as err:
        keypoint_figure(0, **kw)
    assert str(err.value) == f"estimate_px: expected (F, 15, 2) with F = {F} frames, got ({F}, 15, 3)"


def test_no_frames_bad_axis_and_index():
    kw = _sequence()
    with pytest.raises(ValueError, match="frames"):
        keypoint_figure(0, **{**kw, "frames": []})
    with pytest.raises(ValueError, match="view_axis"):
        keypoint_figure(0, **{**kw, "view_axis": (0.0, 1.0, 0.0)})
    with pytest.raises(IndexError, match="out of range"):
        keypoint_figure(F, **kw)
    with pytest.raises(IndexError, match="out of range"):
        keypoint_figure(-1, **kw)


def test_missing_folder_is_a_data_error(tmp_path):
    missing = tmp_path / "nowhere" / "seq.gif"
    with pytest.raises(DataError, match="nowhere"):
        animate_keypoints(missing, **_sequence())
    with pytest.raises(DataError, match="nowhere"):
        save_keypoint_frame(tmp_path / "nowhere" / "f.png", 0, **_sequence())
    assert not (tmp_path / "nowhere").exists()
