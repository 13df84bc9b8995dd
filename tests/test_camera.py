"""The pinhole camera (hgp_ppl.camera): closed-form projections, looking_at,
the JAX twin, points behind the camera, and bad camera files."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hgp_ppl.camera import Camera, depth, in_image, load_camera, project, project_jax, save_camera
from hgp_ppl.errors import ParseError


def simple(**changes) -> Camera:
    values = {"fx": 500.0, "fy": 400.0, "cx": 320.0, "cy": 240.0, "R": np.eye(3), "t": (0.0, 0.0, 1000.0),
              "width": 640, "height": 480}
    values.update(changes)
    return Camera(**values)


def rot_y(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


def test_identity_rotation_closed_form():
    cam = simple()
    # X_c = (100, 50, 2000): u = 500·100/2000 + 320, v = 400·50/2000 + 240
    assert project(cam, [100.0, 50.0, 1000.0]) == pytest.approx([345.0, 250.0])
    assert depth(cam, [100.0, 50.0, 1000.0]) == pytest.approx(2000.0)
    assert project(cam, [0.0, 0.0, 0.0]) == pytest.approx([320.0, 240.0])  # on the axis: the principal point


def test_rotated_camera_closed_form():
    # R = R_y(90°): X_c = (z_w, y_w, −x_w) + t
    cam = simple(R=rot_y(90.0), t=(10.0, -20.0, 3000.0))
    X = np.array([-1000.0, 220.0, 490.0])
    Xc = np.array([490.0 + 10.0, 220.0 - 20.0, 1000.0 + 3000.0])
    assert np.allclose(rot_y(90.0) @ X + (10.0, -20.0, 3000.0), Xc)
    assert project(cam, X) == pytest.approx([500 * Xc[0] / Xc[2] + 320, 400 * Xc[1] / Xc[2] + 240])
    assert np.allclose(cam.center_mm, -rot_y(90.0).T @ np.array([10.0, -20.0, 3000.0]))


def test_batched_shapes_and_jax_twin():
    cam = simple(R=rot_y(30.0))
    pts = np.random.default_rng(0).normal(0, 300, (4, 5, 3))
    uv = project(cam, pts)
    assert uv.shape == (4, 5, 2) and depth(cam, pts).shape == (4, 5)
    assert np.allclose(np.asarray(project_jax(cam, jnp.asarray(pts))), uv, atol=1e-3)
    # A Camera is a PyTree: it can be an argument of a jitted function.
    jitted = jax.jit(project_jax)(cam, jnp.asarray(pts))
    assert np.allclose(np.asarray(jitted), uv, atol=1e-3)


def test_behind_the_camera_is_nan_and_the_gradient_stays_finite():
    cam = simple()  # camera centre at z_w = −1000, looking along +z
    pts = np.array([[0.0, 0.0, -1000.0], [0.0, 0.0, -1500.0], [50.0, 0.0, 0.0], [np.nan, 0.0, 0.0]])
    uv = project(cam, pts)
    assert np.isnan(uv[0]).all() and np.isnan(uv[1]).all() and np.isnan(uv[3]).all()  # Z = 0, Z < 0, NaN
    assert np.isfinite(uv[2]).all()
    assert np.isnan(np.asarray(project_jax(cam, jnp.asarray(pts[:3])))[:2]).all()
    g = jax.grad(lambda p: jnp.nansum(project_jax(cam, p)))(jnp.asarray(pts[:3]))
    assert np.isfinite(np.asarray(g)).all() and np.allclose(np.asarray(g)[:2], 0.0)
    assert list(in_image(cam, uv)) == [False, False, True, False]


def test_looking_at_side_camera():
    target = np.array([250.0, 1000.0, -1200.0])
    cam = Camera.looking_at(target + (4000.0, 0.0, 0.0), target, fx=1000.0, width=1000, height=800)
    assert (cam.cx, cam.cy, cam.fy) == (500.0, 400.0, 1000.0)
    assert project(cam, target) == pytest.approx([500.0, 400.0], abs=1e-9)  # the target: the principal point
    assert depth(cam, target) == pytest.approx(4000.0)
    assert np.allclose(cam.center_mm, target + (4000.0, 0.0, 0.0))
    above = project(cam, target + (0.0, 300.0, 0.0))
    assert above[1] < 400.0 and above[0] == pytest.approx(500.0)  # image y points down
    assert above[1] == pytest.approx(400.0 - 1000.0 * 300.0 / 4000.0)
    # Looking along −x with y up, world +z is to the image's left (right-handed frames).
    assert project(cam, target + (0.0, 0.0, 200.0))[0] < 500.0
    assert np.linalg.det(cam.R) == pytest.approx(1.0) and np.allclose(cam.R @ cam.R.T, np.eye(3))


def test_looking_at_refuses_degenerate_views():
    with pytest.raises(ValueError, match="parallel"):
        Camera.looking_at((0, 5000, 0), (0, 0, 0), fx=1000, width=100, height=100)
    with pytest.raises(ValueError, match="same point"):
        Camera.looking_at((1, 2, 3), (1, 2, 3), fx=1000, width=100, height=100)


def test_constructor_checks_values():
    with pytest.raises(ValueError, match="fx"):
        simple(fx=0.0)
    with pytest.raises(ValueError, match="R: not a rotation"):
        simple(R=np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(ValueError, match="width"):
        simple(width=640.5)


def test_save_and_load_round_trip(tmp_path):
    cam = Camera.looking_at((4000.0, 900.0, 30.0), (0.0, 1000.0, 0.0), fx=1100.0, fy=1050.0, width=1280,
                            height=720)
    path = tmp_path / "cam.json"
    save_camera(path, cam)
    assert load_camera(path) == cam
    assert sorted(json.loads(path.read_text())) == sorted(["fx", "fy", "cx", "cy", "R", "t", "width", "height"])


GOOD = {"fx": 1000.0, "fy": 1000.0, "cx": 500.0, "cy": 400.0, "R": [[1, 0, 0], [0, 1, 0], [0, 0, 1]],
        "t": [0, 0, 4000], "width": 1000, "height": 800}


def variant(**changes) -> str:
    obj = dict(GOOD)
    for k, v in changes.items():
        if v is None:
            obj.pop(k)
        else:
            obj[k] = v
    return json.dumps(obj)


BAD_CAMERAS = [
    ("missing key", variant(cy=None), "missing key 'cy'"),
    ("unknown key", variant(f=1000), "unknown key 'f'"),
    ("NaN focal length", variant(fx=1.0).replace('"fx": 1.0', '"fx": NaN'), "fx: expected a finite number"),
    ("negative focal length", variant(fy=-5), "fy: expected a focal length > 0"),
    ("string principal point", variant(cx="500"), "cx: expected a finite number"),
    ("zero width", variant(width=0), "width: expected an integer > 0"),
    ("fractional height", variant(height=800.5), "height: expected an integer > 0"),
    ("R not 3x3", variant(R=[[1, 0, 0], [0, 1, 0]]), "R: expected a 3×3"),
    ("R ragged", variant(R=[[1, 0, 0], [0, 1], [0, 0, 1]]), "R: expected a 3×3"),
    ("R not orthonormal", variant(R=[[1, 0, 0], [0, 2, 0], [0, 0, 1]]), "R: not a rotation"),
    ("R a reflection", variant(R=[[1, 0, 0], [0, 1, 0], [0, 0, -1]]), "det R"),
    ("R infinite", variant(R=[[1, 0, 0], [0, 1, 0], [0, 0, 1]]).replace("[0, 0, 1]]", "[0, 0, Infinity]]"),
     "R: expected finite numbers"),
    ("R booleans", variant(R=[[True, 0, 0], [0, 1, 0], [0, 0, 1]]), "R: expected a 3×3"),
    ("t of two", variant(t=[0, 0]), "t: expected a list of 3"),
    ("not an object", "[1, 2, 3]", "expected a camera JSON object"),
    ("bad JSON", '{"fx": 1000,\n "fy": }', ":2: bad JSON at column"),
    ("empty file", "  \n", "empty file"),
]


@pytest.mark.parametrize("name,text,expected", BAD_CAMERAS, ids=[c[0] for c in BAD_CAMERAS])
def test_bad_camera_file_is_one_line_naming_file_and_key(tmp_path, name, text, expected):
    path = tmp_path / "bad_cam.json"
    path.write_text(text)
    with pytest.raises(ParseError) as info:
        load_camera(path)
    message = str(info.value)
    assert "\n" not in message and message.startswith(str(path)) and expected in message, message


def test_missing_camera_file(tmp_path):
    with pytest.raises(ParseError, match="cannot read file"):
        load_camera(tmp_path / "nope.json")
