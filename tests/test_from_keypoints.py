"""Perspective observation model and estimate_keypoints: 2D keypoints through a camera -> JSON and BVH."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hgp_ppl.bvh_writer import heading_rotations
from hgp_ppl.camera import Camera, project
from hgp_ppl.kinematics import MARKER_NAMES, MARKERS
from hgp_ppl.observation import Perspective, observe

PELVIS = np.array([250.0, 1000.0, 0.0])


def _camera(distance=4000.0):
    return Camera.looking_at(PELVIS + np.array([distance, 0.0, 0.0]), PELVIS, fx=1000.0, width=1920, height=1080)


def _markers(seed=0):
    """Zero-root markers of a made-up body: pelvis at the origin, ±0.4 m spread."""
    rng = np.random.default_rng(seed)
    m = rng.uniform(-400, 400, (15, 3))
    m[0] = 0.0
    return m.astype(np.float32)


def _obs(points, mask=None):
    return observe(jnp.asarray(points, jnp.float32), None if mask is None else jnp.asarray(mask, jnp.float32))


def test_render_is_camera_projection_of_turned_and_placed_markers():
    cam = _camera()
    pm = Perspective.for_camera(cam)
    m = _markers()
    obs = _obs(np.full((15, 2), 500.0))  # any observation: it fixes the anchor only
    position = {"root_x": jnp.float32(120.0), "root_y": jnp.float32(-30.0), "root_z": jnp.float32(400.0),
                "heading": jnp.float32(2.1)}
    anchor = np.asarray(pm.anchor(obs), np.float64)
    root = anchor + np.array([120.0, -30.0, 400.0])
    Ry = heading_rotations(np.array([2.1]))[0]  # bvh_writer's: +z turns towards (sin h, 0, cos h)
    assert np.allclose(Ry @ [0, 0, 1], [np.sin(2.1), 0, np.cos(2.1)])
    world = root + m.astype(np.float64) @ Ry.T
    want = project(cam, world)
    got = np.asarray(pm.render(jnp.asarray(m), position, obs))
    assert np.allclose(got, want, atol=0.05)  # float32 pixels ~ 1e3
    # The likelihood is the Gaussian in pixels of exactly this image.
    obs2 = _obs(want + 3.0)
    ll = float(pm.log_likelihood(jnp.asarray(m), obs2, position))
    anchor2 = np.asarray(pm.anchor(obs2), np.float64)
    want2 = project(cam, anchor2 + np.array([120.0, -30.0, 400.0]) + m.astype(np.float64) @ Ry.T)
    assert np.all(np.isfinite(want2))
    expect = -0.5 * np.sum((want2 - (want + 3.0)) ** 2) / pm.sigma_px**2
    assert ll == pytest.approx(expect, rel=1e-3, abs=1e-2)
    # COCO: the pelvis and the neck are rendered as midpoints of the hips and shoulders.
    # (Its anchor is lifted by the root's nominal height above the hips' midpoint.)
    coco = Perspective.for_camera(cam, "coco17")
    got = np.asarray(coco.render(jnp.asarray(m), position, obs))
    world = np.asarray(coco.anchor(obs), np.float64) + np.array([120.0, -30.0, 400.0]) + m.astype(np.float64) @ Ry.T
    assert np.allclose(got[0], project(cam, 0.5 * (world[1] + world[2])), atol=0.05)
    assert np.allclose(got[7], project(cam, 0.5 * (world[9] + world[10])), atol=0.05)
    assert np.allclose(got[8], project(cam, world[8]), atol=0.05)


def test_anchor_reads_the_observation_only_and_the_prior_does_not():
    cam = _camera()
    pm = Perspective.for_camera(cam, truncate_px=50.0)
    key = jax.random.PRNGKey(3)
    draw = pm.sample_prior(key)
    assert set(draw) == {"root_x", "root_y", "root_z", "heading"} == set(pm.free_parameters)
    assert pm.free_parameters["heading"] == pytest.approx(np.pi)
    # The prior takes no observation: the same for every frame.
    assert float(pm.log_prior(draw)) == pytest.approx(float(pm.log_prior(pm.sample_prior(key))))
    # A standing body 4 m away: the anchor lands near its pelvis (depth from the pixel height).
    from hgp_ppl.observation import NOMINAL_HEIGHT_MM

    body = np.zeros((15, 3))
    body[:, 1] = np.asarray(NOMINAL_HEIGHT_MM) - NOMINAL_HEIGHT_MM[0]
    body[1:, 2] = np.linspace(-150, 150, 14)
    uv = project(cam, PELVIS + body)
    a = np.asarray(pm.anchor(_obs(uv)))
    assert np.linalg.norm(a - PELVIS) < 50.0
    # ... and it moves with the observation, not with anything else.
    a_far = np.asarray(pm.anchor(_obs(project(cam, PELVIS + [-2000.0, 0, 0] + body))))
    assert a_far[0] == pytest.approx(PELVIS[0] - 2000.0, abs=100.0)
    # One observed keypoint: the default depth, on its ray.
    mask = np.zeros(15)
    mask[0] = 1
    a1 = np.asarray(pm.anchor(_obs(uv, mask)))
    assert np.linalg.norm(cam.R @ a1 + cam.t - [0, 0, pm.default_depth_mm]) < 1.0


def test_points_behind_the_camera_give_finite_likelihood_and_gradients():
    cam = _camera()
    pm = Perspective.for_camera(cam, "coco17")
    m = jnp.asarray(_markers())
    obs = _obs(project(cam, PELVIS + np.asarray(m)))
    # Push the body through and behind the camera (the camera is 4 m at +x).
    position = {"root_x": jnp.float32(4500.0), "root_y": jnp.float32(0.0), "root_z": jnp.float32(0.0),
                "heading": jnp.float32(0.3)}
    img = np.asarray(pm.render(m, position, obs))
    assert np.isnan(img).any()  # some markers have no image ...
    ll = pm.log_likelihood(m, obs, position)
    assert np.isfinite(float(ll)) and float(ll) < -1e5  # ... and cost a large finite penalty
    g_pos, g_m = jax.grad(lambda p, x: pm.log_likelihood(x, obs, p), argnums=(0, 1))(position, m)
    assert all(np.isfinite(float(v)) for v in g_pos.values())
    assert np.all(np.isfinite(np.asarray(g_m)))
    truncated = Perspective.for_camera(cam, truncate_px=30.0)
    assert np.isfinite(float(truncated.log_likelihood(m, obs, position)))


@pytest.fixture(scope="module")
def estimated(model, walk35):
    """estimate_keypoints on 6 frames of 35_01 (noise-free COCO keypoints through a side camera)."""
    from hgp_ppl.data import Trial
    from hgp_ppl.from_keypoints import estimate_keypoints, truth_world_markers
    from hgp_ppl.keypoints import Keypoints, markers_from_keypoints
    from hgp_ppl.project import project_motion

    idx = np.arange(0, 60, 10)
    trial = Trial(walk35.name, walk35.skeleton, walk35.source_skeleton, walk35.motion.select(
        [int(n) for n in walk35.frame_numbers[idx]]), walk35.layout, walk35.channels[idx], walk35.root[idx])
    world = truth_world_markers(trial)
    target = world[:, 0].mean(0)
    cam = Camera.looking_at(target + [4000.0, 0, 0], target, fx=1000.0, width=1920, height=1080)
    raw, visible, _ = project_motion(trial.source_skeleton, trial.motion, cam, "coco17")
    points, mask = markers_from_keypoints(raw, "coco17")
    kp = Keypoints(frames=[int(n) for n in trial.frame_numbers], points=points, mask=mask, raw=raw,
                   confidence=visible.astype(float), format="coco17", source="<synthetic>")
    est = estimate_keypoints(model, kp, cam, particles=100, layers=6, seed=0, truth=trial)
    return est, trial, world


def test_estimate_keypoints_recovers_the_root(estimated):
    est, trial, world = estimated
    F = len(trial)
    assert est.positions_mm.shape == (F, 15, 3) and est.root_positions_mm.shape == (F, 3)
    # The root: the body's image size fixes its depth to about the ratio of the
    # model's body to the subject's (a few % of 4 m) plus the pose's error;
    # 250 mm is 6 % of the distance (measured: about 100 mm).
    err = np.linalg.norm(est.root_positions_mm - world[:, 0], axis=1)
    assert np.all(err < 250.0), err
    # The pelvis of positions_mm is the root.
    assert np.allclose(est.positions_mm[:, 0], est.root_positions_mm, atol=1e-3)
    assert np.all(np.isfinite(est.mpjpe_mm)) and np.all(np.isfinite(est.pa_mpjpe_mm))
    assert np.mean(est.pa_mpjpe_mm) <= np.mean(est.mpjpe_mm)  # (per frame not always: Procrustes is least squares)
    assert set(est.zero_root) == {"optimistic_error_mm", "weighted_error_mm", "expected_error_mm"}


def test_json_shape(estimated):
    est, trial, _ = estimated
    out = json.loads(json.dumps(est.to_json(), allow_nan=False))
    assert out["frames"] == [int(n) for n in trial.frame_numbers]
    assert out["marker_names"] == list(MARKER_NAMES)
    pos = np.asarray(out["positions_mm"])
    assert pos.shape == (len(trial), 15, 3)
    assert isinstance(out["mpjpe_mm"], float) and isinstance(out["pa_mpjpe_mm"], float)
    assert len(out["headings_rad"]) == len(trial)


def test_bvh_reads_back_at_the_json_markers(estimated, tmp_path):
    from hgp_ppl.bvh import bvh_positions, parse_bvh

    est, trial, _ = estimated
    path = tmp_path / "out.bvh"
    est.write_bvh(path, fps=3.0)
    bvh = parse_bvh(path, mm_per_unit=1.0)
    Q = bvh_positions(bvh)
    names = list(bvh.joint_names)
    pos = np.asarray(est.to_json()["positions_mm"])
    assert Q.shape[0] == len(trial)
    # The pelvis marker is the root joint.
    assert np.max(np.abs(Q[:, names.index("root")] - pos[:, 0])) < 1.0
    # Markers at a bone's start are the BVH joint of that bone.
    for m, (name, bone, end) in enumerate(MARKERS):
        if end == "start" and bone in names:
            assert np.max(np.abs(Q[:, names.index(bone)] - pos[:, m])) < 1.0, name


def test_the_command_line_from_a_keypoint_file_to_json_and_bvh(model, data_dir, tmp_path, capsys):
    """hgp-ppl project, then hgp-ppl estimate --keypoints with --truth, --json and --bvh."""
    from hgp_ppl import cli
    from hgp_ppl.bvh import parse_bvh
    from hgp_ppl.camera import save_camera

    model.save(tmp_path / "model.npz")
    save_camera(tmp_path / "cam.json", Camera.looking_at((4250.0, 1000.0, 0.0), (250.0, 1000.0, 0.0), fx=1000.0,
                                                         width=1920, height=1080))
    d = data_dir / "35"
    assert cli.main(["project", "--asf", str(d / "35.asf"), "--amc", str(d / "35_01.amc"), "--frames", "1:60:10",
                     "--camera", str(tmp_path / "cam.json"), "--format", "coco17", "--out",
                     str(tmp_path / "kp.json")]) == 0
    base = ["estimate", "--model", str(tmp_path / "model.npz"), "--keypoints", str(tmp_path / "kp.json"),
            "--quiet", "--data-dir", str(data_dir)]
    assert cli.main([*base, "--camera", str(tmp_path / "cam.json"), "--particles", "100", "--layers", "6",
                     "--truth", "35_01:1:60:10", "--json", str(tmp_path / "out.json"), "--bvh",
                     str(tmp_path / "out.bvh"), "--fps", "12"]) == 0
    out = json.loads((tmp_path / "out.json").read_text())
    assert out["frames"] == list(range(1, 60, 10))
    assert np.asarray(out["positions_mm"]).shape == (6, 15, 3)
    assert 0 < out["pa_mpjpe_mm"] <= out["mpjpe_mm"] < 1000
    bvh = parse_bvh(tmp_path / "out.bvh")
    assert bvh.motion.shape[0] == 6 and bvh.frame_time == pytest.approx(1 / 12)
    # An independent reader (bvhio, from PyPI) finds the JSON's 15 markers at the BVH's joints.
    from test_bvh_writer import _bvhio_points

    names, joints, _, _ = _bvhio_points(tmp_path / "out.bvh")
    rows = [names.index("root" if bone == "root" else (bone if end == "start" else f"{bone} End Site"))
            for _, bone, end in MARKERS]
    assert np.abs(joints[:, rows] - np.asarray(out["positions_mm"])).max() < 1.0
    # Without a camera: weak perspective (no MPJPE: its world is the image's), and the animation.
    assert cli.main([*base, "--particles", "50", "--layers", "4", "--truth", "35_01:1:60:10", "--json",
                     str(tmp_path / "weak.json"), "--animation", str(tmp_path / "out.gif")]) == 0
    weak = json.loads((tmp_path / "weak.json").read_text())
    assert weak["camera"] == "weak-perspective" and weak["mpjpe_mm"] is None and weak["pa_mpjpe_mm"] > 0
    assert weak["tracked_passes"] == 1 and np.asarray(weak["positions_mm"]).shape == (6, 15, 3)
    from PIL import Image

    with Image.open(tmp_path / "out.gif") as gif:
        assert gif.n_frames == 6
    capsys.readouterr()
    for argv, text in (([*base, "--track-passes", "-1"], "--track-passes must be >= 0"),
                       ([*base, "--camera", str(tmp_path / "cam.json"), "--test", "35_01:1:9"], "drop --test")):
        assert cli.main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and text in err[0], err


# ---------------------------------------------------------------- weak perspective and tracking


def _upright(scale_to=1.0):
    """Zero-root markers whose heights are the nominal ones (pelvis at 0)."""
    from hgp_ppl.observation import NOMINAL_HEIGHT_MM

    m = np.zeros((15, 3))
    m[:, 1] = np.asarray(NOMINAL_HEIGHT_MM) - NOMINAL_HEIGHT_MM[0]
    m[:, 0] = np.linspace(-200, 200, 15)
    m[:, 2] = np.linspace(100, -100, 15)
    m -= m[0]  # the pelvis at the origin
    return (scale_to * m).astype(np.float32)


def test_weak_perspective_is_a_scaled_orthographic_view():
    from hgp_ppl.weak_perspective import WeakPerspective

    wp = WeakPerspective.for_keypoints(width=1000, height=800)
    assert (wp.cx, wp.cy) == (500.0, 400.0)
    m = _upright()
    s_true, root = 0.3, np.array([400.0, 900.0, 0.0])
    uv = np.stack([500.0 + s_true * (root[0] + m[:, 0]), 400.0 - s_true * (root[1] + m[:, 1])], -1)
    obs = _obs(uv)
    # The anchor reads the scale off the nominal heights exactly, and the root at the observed pelvis.
    assert float(wp.anchor_scale(obs)) == pytest.approx(s_true, rel=1e-5)
    assert np.allclose(np.asarray(wp.anchor(obs)), root, atol=0.05)
    zero = {"root_x": jnp.float32(0), "root_y": jnp.float32(0), "log_scale": jnp.float32(0),
            "heading": jnp.float32(0)}
    assert np.allclose(np.asarray(wp.render(jnp.asarray(m), zero, obs)), uv, atol=0.05)
    assert float(wp.log_likelihood(jnp.asarray(m), obs, zero)) == pytest.approx(0.0, abs=1e-3)
    # A scale change keeps the root's pixel and scales the limbs about it.
    big = dict(zero, log_scale=jnp.float32(np.log(1.5)))
    got = np.asarray(wp.render(jnp.asarray(m), big, obs))
    assert np.allclose(got[0], uv[0], atol=0.05)
    assert np.allclose(got - got[0], 1.5 * (uv - uv[0]), atol=0.05)
    assert float(wp.scale(big, obs)) == pytest.approx(1.5 * s_true, rel=1e-5)
    # The world root follows: its pixel is u = cx + s · X.
    r = np.asarray(wp.root_position(big, obs))
    assert 500.0 + 1.5 * s_true * r[0] == pytest.approx(uv[0, 0], abs=0.05)
    # Heading turns about +y: a half turn mirrors x and z about the pelvis.
    half = dict(zero, heading=jnp.float32(np.pi))
    w = np.asarray(wp.world_markers(jnp.asarray(m), half, obs))
    assert np.allclose(w[:, 0] - w[0, 0], -(m[:, 0] - m[0, 0]), atol=1e-2)
    assert np.allclose(w[:, 1] - w[0, 1], m[:, 1] - m[0, 1], atol=1e-2)


def test_an_anchored_observation_centres_the_root_and_heading():
    from hgp_ppl.observation import anchored
    from hgp_ppl.weak_perspective import WeakPerspective

    pm = Perspective.for_camera(_camera())
    obs = _obs(np.full((15, 2), 500.0))
    tracked = anchored(obs, [10.0, 20.0, 30.0], 0.5, 2.0)
    pos = {"root_x": jnp.float32(1.0), "root_y": jnp.float32(2.0), "root_z": jnp.float32(3.0),
           "heading": jnp.float32(0.25)}
    assert np.allclose(np.asarray(pm.root_position(pos, tracked)), [11.0, 22.0, 33.0])
    assert float(pm.heading(pos, tracked)) == pytest.approx(0.75)
    assert float(pm.heading(pos, obs)) == pytest.approx(0.25)
    wp = WeakPerspective()
    wpos = {"root_x": jnp.float32(1.0), "root_y": jnp.float32(2.0), "log_scale": jnp.float32(0.0),
            "heading": jnp.float32(0.0)}
    assert float(wp.scale(wpos, tracked)) == pytest.approx(2.0)
    assert np.allclose(np.asarray(wp.root_position(wpos, tracked)), [11.0, 22.0, 30.0])


def test_robust_lines_follow_a_steady_motion_and_ignore_outliers():
    from hgp_ppl.from_keypoints import circular_median, robust_heading_line, robust_line

    t = np.array([1.0, 5, 9, 13, 17, 25, 29])  # a gap: frame 21 is missing
    x = np.stack([3.0 * t + 10, -t], -1)
    assert np.allclose(robust_line(t, x, 2), x)  # exact on a line, the ends included
    bad = x.copy()
    bad[3, 0] += 500.0  # one outlier in each window of 5
    assert np.allclose(robust_line(t, bad, 2)[:, 0], x[:, 0])
    assert np.allclose(robust_line(t, x, 0), x)
    # Headings either side of ±π: the circular median stays near π, where an average of the numbers is 0.
    h = np.array([3.1, -3.1, 3.05, -3.12, 3.0])
    assert np.all(np.cos(circular_median(h, 2)) < -0.99)
    # A person turning steadily through ±π is followed.
    turn = np.angle(np.exp(1j * (3.0 + 0.05 * t)))
    got = robust_heading_line(t, turn, 2)
    assert np.allclose(np.angle(np.exp(1j * (got - turn))), 0.0, atol=1e-9)


def test_track_config_errors():
    from hgp_ppl.errors import DataError
    from hgp_ppl.from_keypoints import TrackConfig, track_config

    assert track_config(None) == TrackConfig() and track_config(False).passes == 0
    assert track_config({"passes": 2, "window": 3}) == TrackConfig(passes=2, window=3)
    for bad, text in (({"passes": -1}, "passes"), ({"window": 1.5}, "window"), ({"root_sd_mm": 0}, "root_sd_mm"),
                      ({"speed": 1}, "unknown option"), ("yes", "must be True")):
        with pytest.raises(DataError, match=text):
            track_config(bad)


@pytest.mark.slow
def test_tracking_steadies_the_root(model, walk35, monkeypatch):
    """On 24 noisy frames of 35_01 seen from the side, the tracked pass' root
    is nearer the truth than every frame's own (measured on the 90-frame
    benchmark: 122 -> 71 mm), and the world error falls with it.

    The frames run in chunks of 3, the chunk size of the ``estimated``
    fixture's 6 frames, so both passes reuse its two compiled searches (same
    sampler, budget and camera model; the camera is data); each frame has its
    own key, so the chunking changes no answer beyond float rounding."""
    from hgp_ppl import estimate as estimate_module

    monkeypatch.setattr(estimate_module, "CHUNK", 3)
    from hgp_ppl.data import Trial
    from hgp_ppl.from_keypoints import estimate_keypoints, keypoint_observation_model, prepare_keypoints
    from hgp_ppl.keypoints import Keypoints, markers_from_keypoints
    from hgp_ppl.project import project_motion

    idx = np.arange(24)  # AMC frames 1, 5, ..., 93
    trial = Trial(walk35.name, walk35.skeleton, walk35.source_skeleton, walk35.motion.select(
        [int(n) for n in walk35.frame_numbers[idx]]), walk35.layout, walk35.channels[idx], walk35.root[idx])
    from hgp_ppl.from_keypoints import truth_world_markers

    target = truth_world_markers(trial)[:, 0].mean(0)
    cam = Camera.looking_at(target + [4000.0, 0, 0], target, fx=1000.0, width=1920, height=1080)
    raw, visible, _ = project_motion(trial.source_skeleton, trial.motion, cam, "coco17", noise_px=3.0, drop=0.1,
                                     seed=0)
    points, mask = markers_from_keypoints(raw, "coco17")
    kp = Keypoints(frames=[int(n) for n in trial.frame_numbers], points=points, mask=mask, raw=raw,
                   confidence=visible.astype(float), format="coco17", source="<synthetic>")
    om = keypoint_observation_model(cam, "coco17")
    plan = prepare_keypoints(model, om, particles=100, layers=6, track={"passes": 1})
    tracked = estimate_keypoints(model, kp, cam, seed=0, truth=trial, prepared=plan)
    single = estimate_keypoints(model, kp, cam, seed=0, truth=trial, prepared=type(plan)(plan.first, None, plan.track))
    assert tracked.tracked_passes == 1 and single.tracked_passes == 0
    assert tracked.logdensity_evaluations == 2 * single.logdensity_evaluations
    truth_root = tracked.truth_positions_mm[:, 0]

    def root_err(e):
        return np.mean(np.linalg.norm(e.root_positions_mm - truth_root, axis=1))

    assert root_err(tracked) < root_err(single) - 10.0, (root_err(tracked), root_err(single))
    assert np.mean(tracked.mpjpe_mm) < np.mean(single.mpjpe_mm)
