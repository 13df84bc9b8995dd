"""2D keypoint files (hgp_ppl.keypoints), the 15-marker correspondence, the
MPJPE / PA-MPJPE metrics and ``hgp-ppl project`` end to end on 35_01."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hgp_ppl import cli, kinematics
from hgp_ppl.errors import ParseError
from hgp_ppl.keypoints import (
    COCO17,
    H36M17,
    MARKER_NAMES,
    MARKER_SOURCES,
    markers_from_keypoints,
    read_coco,
    read_h36m,
    read_keypoints,
    write_coco,
    write_h36m,
)
from hgp_ppl.metrics import mpjpe_mm, pa_mpjpe_mm, procrustes_align
from hgp_ppl.project import KEYPOINT_JOINTS, configure_project, run_project

M = {name: i for i, name in enumerate(MARKER_NAMES)}
C = {name: i for i, name in enumerate(COCO17)}
H = {name: i for i, name in enumerate(H36M17)}


def test_tables_agree_with_the_library(skel35):
    assert MARKER_NAMES == kinematics.MARKER_NAMES
    assert len(COCO17) == len(H36M17) == 17
    for fmt, names in (("coco17", COCO17), ("h36m17", H36M17)):
        assert set(MARKER_SOURCES[fmt]) == set(MARKER_NAMES)
        assert all(n in names for alts in MARKER_SOURCES[fmt].values() for alt in alts for n in alt)
        assert len(KEYPOINT_JOINTS[fmt]) == 17
        for src in KEYPOINT_JOINTS[fmt]:
            assert src is None or src[0] == "root" or skel35.has_bone(src[0])


# ---------------------------------------------------------------- COCO


def person(image_id, points=None, *, score=0.9, category=1, v=2.0):
    """A COCO result entry: keypoint j at (10 j + image_id, 5 j) unless given."""
    kp = []
    for j in range(17):
        x, y = points[j] if points is not None else (10.0 * j + image_id, 5.0 * j)
        kp += [x, y, v[j] if isinstance(v, (list, tuple)) else v]
    return {"image_id": image_id, "category_id": category, "keypoints": kp, "score": score}


def write(tmp_path, obj, name="kp.json"):
    path = tmp_path / name
    path.write_text(obj if isinstance(obj, str) else json.dumps(obj))
    return path


def test_coco_keeps_the_best_person_and_skips_other_categories(tmp_path):
    low = person(3, score=0.2)
    high = person(3, [(1000.0 + j, 7.0) for j in range(17)], score=0.95)
    tie = person(3, [(2000.0, 7.0)] * 17, score=0.95)  # a tie: the first in the file wins
    dog = person(4, score=1.0, category=18)
    path = write(tmp_path, [low, high, person(0), tie, dog, person(7)])
    kp = read_coco(path)
    assert kp.frames == [0, 3, 7]  # sorted; images 1, 2, 4 (a dog only), 5, 6 absent
    assert kp.format == "coco17" and kp.source == str(path) and len(kp) == 3
    assert kp.raw.shape == (3, 17, 2) and kp.confidence.shape == (3, 17)
    assert kp.points.shape == (3, 15, 2) and kp.mask.shape == (3, 15) and kp.mask.dtype == bool
    assert kp.raw[1, 0, 0] == 1000.0  # the 0.95 person of image 3
    assert kp.points[1, M["lwrist"]].tolist() == [1000.0 + C["left_wrist"], 7.0]


def test_coco_v_zero_and_min_confidence_are_missing(tmp_path):
    v = [0.9] * 17
    v[C["left_wrist"]] = 0.0
    v[C["right_knee"]] = -1.0
    v[C["left_ankle"]] = 0.3
    kp = read_coco(write(tmp_path, [person(5, v=v)]))
    assert not kp.mask[0, M["lwrist"]] and not kp.mask[0, M["rknee"]] and kp.mask[0, M["lfoot"]]
    assert np.isnan(kp.points[0, M["lwrist"]]).all() and np.isnan(kp.raw[0, C["left_wrist"]]).all()
    assert kp.confidence[0, C["left_ankle"]] == 0.3
    strict = read_coco(write(tmp_path, [person(5, v=v)]), min_confidence=0.5)
    assert not strict.mask[0, M["lfoot"]] and strict.mask[0, M["lknee"]]
    with pytest.raises(ValueError, match="min_confidence"):
        read_coco(write(tmp_path, [person(5)]), min_confidence=-1)


def test_coco_derived_markers():
    raw = np.arange(17 * 2, dtype=float).reshape(17, 2)
    pts, mask = markers_from_keypoints(raw, "coco17")
    assert mask.all()
    assert pts[M["pelvis"]] == pytest.approx((raw[C["left_hip"]] + raw[C["right_hip"]]) / 2)
    assert pts[M["neck"]] == pytest.approx((raw[C["left_shoulder"]] + raw[C["right_shoulder"]]) / 2)
    assert pts[M["head"]] == pytest.approx(raw[C["nose"]])
    assert pts[M["lfoot"]] == pytest.approx(raw[C["left_ankle"]])
    # Derived only when both sources are present; the head falls back on the ears' midpoint.
    raw[C["right_hip"]] = np.nan
    raw[C["nose"]] = np.nan
    pts, mask = markers_from_keypoints(raw, "coco17")
    assert not mask[M["pelvis"]] and np.isnan(pts[M["pelvis"]]).all() and not mask[M["rhip"]]
    assert mask[M["lhip"]] and mask[M["head"]]
    assert pts[M["head"]] == pytest.approx((raw[C["left_ear"]] + raw[C["right_ear"]]) / 2)
    raw[C["left_ear"]] = np.nan
    assert not markers_from_keypoints(raw, "coco17")[1][M["head"]]


def test_h36m_correspondence():
    raw = np.random.default_rng(1).normal(500, 100, (2, 17, 2))
    pts, mask = markers_from_keypoints(raw, "h36m17")
    assert mask.all()
    for marker, joint in (("pelvis", "pelvis"), ("rfoot", "r_ankle"), ("neck", "thorax"), ("head", "head"),
                          ("lwrist", "l_wrist"), ("rshoulder", "r_shoulder")):
        assert np.array_equal(pts[:, M[marker]], raw[:, H[joint]])


def entry(**changes):
    e = person(0)
    for k, v in changes.items():
        if v is None:
            e.pop(k)
        else:
            e[k] = v
    return e


GOOD = json.dumps([person(0)])
BAD_COCO = [
    ("not a list", json.dumps({"annotations": []}), None, "expected a JSON list"),
    ("entry not an object", [person(0), person(1), [1, 2]], 2, "expected an object"),
    ("missing keypoints", [person(0), entry(keypoints=None)], 1, "missing key 'keypoints'"),
    ("missing image_id", [entry(image_id=None)], 0, "missing key 'image_id'"),
    ("missing score", [person(0), person(1), person(2), entry(score=None)], 3, "missing key 'score'"),
    ("50 keypoint values", [entry(keypoints=[1.0] * 50)], 0, "keypoints must be 51 numbers"),
    ("keypoints a string", [entry(keypoints="1 2 3")], 0, "keypoints must be 51 numbers"),
    ("keypoint a string", [entry(keypoints=[1.0] * 10 + ["x"] + [1.0] * 40)], 0, "keypoints[10]"),
    ("keypoint null", [entry(keypoints=[1.0] * 50 + [None])], 0, "keypoints[50]"),
    ("non-finite keypoint", GOOD.replace('"keypoints": [0.0', '"keypoints": [NaN', 1), 0, "keypoints[0] is nan"),
    ("infinite score", GOOD.replace('"score": 0.9', '"score": Infinity'), 0, "score must be a finite"),
    ("image_id a float", [entry(image_id=1.5)], 0, "image_id must be an integer"),
    ("image_id a string", [person(0), entry(image_id="7")], 1, "image_id must be an integer"),
    ("image_id negative", [entry(image_id=-1)], 0, "image_id must be an integer >= 0"),
    ("image_id a boolean", [entry(image_id=True)], 0, "image_id must be an integer"),
    ("category_id a string", [entry(category_id="person")], 0, "category_id must be an integer"),
    ("bad JSON", '[\n {"image_id": 0,\n  "keypoints": [1, 2,, 3]}\n]', None, ":3: bad JSON at column"),
    ("empty file", "", None, "empty file"),
    ("empty list", "[]", None, "no person detections"),
    ("no person", [entry(category_id=2)], None, "no person detections"),
    ("not UTF-8", b'[{"image_id": 0, "x": "\xff"}]', None, "not UTF-8"),
]


@pytest.mark.parametrize("name,content,index,expected", BAD_COCO, ids=[c[0] for c in BAD_COCO])
def test_bad_coco_file_is_one_line_naming_file_and_entry(tmp_path, name, content, index, expected):
    path = tmp_path / "bad.json"
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        write(tmp_path, content, "bad.json")
    with pytest.raises(ParseError) as info:
        read_coco(path)
    message = str(info.value)
    assert "\n" not in message and message.startswith(str(path)) and expected in message, message
    if index is not None:
        assert f": entry {index}: " in message, message


def test_coco_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    raw = rng.uniform(0, 1000, (4, 17, 2)).round(4)
    visible = rng.random((4, 17)) > 0.3
    path = tmp_path / "out.json"
    write_coco(path, [10, 14, 18, 22], raw, visible)
    kp = read_keypoints(path, "coco17")
    assert kp.frames == [10, 14, 18, 22]
    assert np.array_equal(np.isfinite(kp.raw[..., 0]), visible)
    assert np.allclose(kp.raw[visible], raw[visible])
    assert np.array_equal(kp.confidence, visible.astype(float))
    assert [e["score"] for e in json.loads(path.read_text())] == [1.0] * 4
    with pytest.raises(ValueError, match="frame numbers"):
        write_coco(path, [1, 2], raw, visible)


# ---------------------------------------------------------------- Human3.6M-17


def test_h36m_npy_and_npz(tmp_path):
    raw = np.random.default_rng(2).uniform(0, 500, (3, 17, 2)).astype(np.float32)
    raw[1, H["l_wrist"], 0] = np.nan
    np.save(tmp_path / "a.npy", raw)
    kp = read_h36m(tmp_path / "a.npy")
    assert kp.frames == [0, 1, 2] and kp.format == "h36m17"
    assert not kp.mask[1, M["lwrist"]] and kp.mask[0, M["lwrist"]] and kp.mask[1, M["rwrist"]]
    assert np.isnan(kp.raw[1, H["l_wrist"]]).all() and kp.confidence[1, H["l_wrist"]] == 0.0
    assert np.allclose(kp.points[2, M["pelvis"]], raw[2, H["pelvis"]])
    conf = np.full((3, 17), 0.8)
    conf[0, H["head"]] = 0.1
    np.savez(tmp_path / "b.npz", keypoints=raw, confidence=conf, frames=np.array([5, 9, 13]))
    kp = read_keypoints(tmp_path / "b.npz", "h36m17", min_confidence=0.5)
    assert kp.frames == [5, 9, 13] and not kp.mask[0, M["head"]] and kp.mask[1, M["head"]]
    np.savez(tmp_path / "c.npz", keypoints=raw)  # confidence and frames optional
    assert read_h36m(tmp_path / "c.npz").frames == [0, 1, 2]


def test_h36m_round_trip(tmp_path):
    raw = np.random.default_rng(3).uniform(0, 500, (2, 17, 2))
    conf = np.ones((2, 17))
    conf[1, 4] = 0.0
    write_h36m(tmp_path / "k.npz", [3, 8], raw, conf)
    kp = read_h36m(tmp_path / "k.npz")
    assert kp.frames == [3, 8] and np.array_equal(kp.confidence, conf)
    assert np.isnan(kp.raw[1, 4]).all() and np.array_equal(np.delete(kp.raw[1], 4, 0), np.delete(raw[1], 4, 0))
    with np.load(tmp_path / "k.npz") as z:
        assert sorted(z.files) == ["confidence", "frames", "keypoints"] and z["frames"].dtype == np.int64


def _bad_h36m(tmp_path, case):
    path = tmp_path / "bad.npz"
    ok = np.zeros((3, 17, 2))
    if case == "wrong shape":
        np.save(tmp_path / "bad.npy", np.zeros((3, 15, 2)))
        return tmp_path / "bad.npy"
    if case == "3d points":
        np.save(tmp_path / "bad.npy", np.zeros((3, 17, 3)))
        return tmp_path / "bad.npy"
    if case == "boolean dtype":
        np.save(tmp_path / "bad.npy", np.zeros((3, 17, 2), dtype=bool))
        return tmp_path / "bad.npy"
    if case == "pickled objects":
        np.save(tmp_path / "bad.npy", np.array([{"a": 1}, None], dtype=object), allow_pickle=True)
        return tmp_path / "bad.npy"
    if case == "infinite point":
        bad = ok.copy()
        bad[0, 0, 0] = np.inf
        np.savez(path, keypoints=bad)
    elif case == "no keypoints array":
        np.savez(path, points=ok)
    elif case == "confidence shape":
        np.savez(path, keypoints=ok, confidence=np.ones((3, 16)))
    elif case == "confidence NaN":
        np.savez(path, keypoints=ok, confidence=np.full((3, 17), np.nan))
    elif case == "frames not increasing":
        np.savez(path, keypoints=ok, frames=np.array([4, 2, 9]))
    elif case == "frames floats":
        np.savez(path, keypoints=ok, frames=np.array([0.0, 1.0, 2.0]))
    elif case == "no frames":
        np.savez(path, keypoints=np.zeros((0, 17, 2)))
    elif case == "a text file":
        path.write_text("keypoints 1 2 3\n")
    elif case == "truncated":
        np.savez(path, keypoints=ok)
        path.write_bytes(path.read_bytes()[:100])
    return path


BAD_H36M = [
    ("wrong shape", "the array: expected shape (T, 17, 2), got (3, 15, 2)"),
    ("3d points", "expected shape (T, 17, 2)"),
    ("boolean dtype", "the array: expected numbers, got dtype bool"),
    ("pickled objects", "pickled"),
    ("infinite point", "keypoints: holds an infinite value"),
    ("no keypoints array", "no array 'keypoints'"),
    ("confidence shape", "confidence: expected shape (3, 17)"),
    ("confidence NaN", "confidence: holds a non-finite value"),
    ("frames not increasing", "frames: expected increasing integers"),
    ("frames floats", "frames: expected integers"),
    ("no frames", "no frames"),
    ("a text file", "not a .npy or .npz file"),
    ("truncated", "corrupt"),
]


@pytest.mark.parametrize("case,expected", BAD_H36M, ids=[c[0] for c in BAD_H36M])
def test_bad_h36m_file_is_one_line_naming_file(tmp_path, case, expected):
    path = _bad_h36m(tmp_path, case)
    with pytest.raises(ParseError) as info:
        read_h36m(path)
    message = str(info.value)
    assert "\n" not in message and message.startswith(str(path)) and expected in message, message


def test_read_keypoints_refuses_unknown_format(tmp_path):
    with pytest.raises(ValueError, match="coco17, h36m17"):
        read_keypoints(tmp_path / "x.json", "openpose25")


# ---------------------------------------------------------------- metrics


def _random_rotation(rng) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def test_pa_mpjpe_is_zero_for_a_similarity_transform():
    rng = np.random.default_rng(4)
    pred = rng.normal(0, 300, (5, 15, 3))
    R = np.stack([_random_rotation(rng) for _ in range(5)])
    s = np.array([0.5, 1.0, 1.3, 2.0, 0.9])
    t = rng.normal(0, 1000, (5, 3))
    truth = s[:, None, None] * np.einsum("fij,fkj->fki", R, pred) + t[:, None, :]
    assert pa_mpjpe_mm(pred, truth) == pytest.approx(np.zeros(5), abs=1e-6)
    assert (mpjpe_mm(pred, truth) > 100).all()
    _, s_hat, R_hat, t_hat = procrustes_align(pred, truth)
    assert np.allclose(s_hat, s) and np.allclose(R_hat, R) and np.allclose(t_hat, t)


def test_mpjpe_of_a_known_offset_and_mask():
    truth = np.random.default_rng(5).normal(0, 300, (2, 15, 3))
    pred = truth.copy()
    pred[:, 3] += (30.0, 40.0, 0.0)  # one joint 50 mm off
    assert mpjpe_mm(pred, truth) == pytest.approx([50 / 15, 50 / 15])
    mask = np.ones(15, bool)
    mask[3] = False
    pred[:, 3] = np.nan  # a masked-out joint does not count, NaN or not
    assert mpjpe_mm(pred, truth, mask) == pytest.approx([0.0, 0.0])
    assert pa_mpjpe_mm(pred, truth, mask) == pytest.approx([0.0, 0.0], abs=1e-6)
    with pytest.raises(ValueError, match="one shape"):
        mpjpe_mm(pred[:, :3], truth)


def test_pa_mpjpe_never_reflects():
    pred = np.random.default_rng(6).normal(0, 300, (15, 3))
    mirrored = pred * (-1.0, 1.0, 1.0)  # a mirror image: no rotation maps one onto the other
    aligned, _, R, _ = procrustes_align(pred, mirrored)
    assert np.linalg.det(R) == pytest.approx(1.0)
    assert pa_mpjpe_mm(pred, mirrored) > 1.0  # a reflection would have made it 0
    # The best similarity in least squares: no worse than translation alone, yet the mirror image is not reached.
    shifted = pred - pred.mean(0) + mirrored.mean(0)
    assert ((aligned - mirrored) ** 2).sum() <= ((shifted - mirrored) ** 2).sum() + 1e-6
    assert not np.allclose(aligned, mirrored, atol=1.0)


def test_pa_mpjpe_mask_is_the_subset():
    rng = np.random.default_rng(7)
    pred, truth = rng.normal(0, 300, (2, 3, 15, 3))
    mask = rng.random((3, 15)) > 0.3
    for f in range(3):
        assert pa_mpjpe_mm(pred, truth, mask)[f] == pytest.approx(pa_mpjpe_mm(pred[f, mask[f]], truth[f, mask[f]]))
        assert mpjpe_mm(pred, truth, mask)[f] == pytest.approx(mpjpe_mm(pred[f, mask[f]], truth[f, mask[f]]))


# ---------------------------------------------------------------- hgp-ppl project, end to end

FRAMES = "1:40:4"
FRAME_LIST = list(range(1, 40, 4))


@pytest.fixture
def project_cli(monkeypatch):
    """``hgp-ppl project`` in COMMANDS (whether or not cli.py lists it yet)."""
    monkeypatch.setitem(cli.COMMANDS, "project", cli.Command("project", configure_project, run_project))
    return cli.main


@pytest.fixture(scope="module")
def scene(tmp_path_factory, data_dir):
    """A side camera 4 m from 35_01's mean pelvis over the frames, its file and
    the markers of those frames from ``hgp-ppl markers`` (an independent path)."""
    from hgp_ppl.camera import Camera, save_camera

    d = tmp_path_factory.mktemp("project")
    asf, amc = data_dir / "35" / "35.asf", data_dir / "35" / "35_01.amc"
    assert cli.main(["markers", "--asf", str(asf), "--amc", str(amc), "--frames", FRAMES,
                     "--out", str(d / "markers.json")]) == 0
    markers = json.loads((d / "markers.json").read_text())
    positions = np.asarray(markers["positions_mm"])
    pelvis = positions[:, M["pelvis"]].mean(0)
    cam = Camera.looking_at(pelvis + (4000.0, 0.0, 0.0), pelvis, fx=1000.0, width=1000, height=1000)
    save_camera(d / "cam.json", cam)
    return {"dir": d, "asf": str(asf), "amc": str(amc), "cam": cam, "camera": str(d / "cam.json"),
            "markers": positions, "marker_frames": markers["frames"]}


def _project(project_cli, scene, fmt, out, *extra):
    argv = ["project", "--asf", scene["asf"], "--amc", scene["amc"], "--frames", FRAMES,
            "--camera", scene["camera"], "--format", fmt, "--out", str(out), *extra]
    return project_cli(argv)


def test_project_coco_noise_free_matches_the_markers(project_cli, scene, capsys):
    from hgp_ppl.camera import project

    out = scene["dir"] / "coco.json"
    assert _project(project_cli, scene, "coco17", out) == 0
    assert "10 frames, 130 of 170 coco17 keypoints visible" in capsys.readouterr().out
    kp = read_keypoints(out, "coco17")
    assert kp.frames == FRAME_LIST == scene["marker_frames"]
    expected = project(scene["cam"], scene["markers"])  # (T, 15, 2)
    for joint, marker in (("nose", "head"), ("left_shoulder", "lshoulder"), ("right_elbow", "relbow"),
                          ("left_wrist", "lwrist"), ("right_hip", "rhip"), ("left_knee", "lknee"),
                          ("right_ankle", "rfoot")):
        assert np.allclose(kp.raw[:, C[joint]], expected[:, M[marker]], atol=0.01), joint
    for joint in ("left_eye", "right_eye", "left_ear", "right_ear"):  # no face points: missing
        assert np.isnan(kp.raw[:, C[joint]]).all() and (kp.confidence[:, C[joint]] == 0).all()
    assert kp.mask.all()  # every marker observed, pelvis and neck derived
    hips = (expected[:, M["lhip"]] + expected[:, M["rhip"]]) / 2
    assert np.allclose(kp.points[:, M["pelvis"]], hips, atol=0.01)
    assert np.allclose(kp.points[:, M["head"]], expected[:, M["head"]], atol=0.01)
    # The subject is in the picture, a person of ~1.7 m at 4 m: ~400 px tall.
    height = kp.points[:, M["lfoot"], 1] - kp.points[:, M["head"], 1]
    assert (height > 300).all() and (height < 500).all()


def test_project_h36m_noise_free_matches_the_joints(project_cli, scene, skel35):
    import jax

    from hgp_ppl.acclaim import parse_amc
    from hgp_ppl.camera import project
    from hgp_ppl.pose import motion_channels, motion_root

    out = scene["dir"] / "h36m.npz"
    assert _project(project_cli, scene, "h36m17", out) == 0
    kp = read_keypoints(out, "h36m17")
    assert kp.frames == FRAME_LIST and kp.mask.all() and (kp.confidence == 1).all()
    expected = project(scene["cam"], scene["markers"])
    assert np.allclose(kp.points, expected, atol=0.01)  # every marker has its own h36m joint
    # spine and neck_nose, straight from the kinematics
    motion = parse_amc(scene["amc"], skel35).select(FRAME_LIST)
    kin = kinematics.build(skel35)
    joints = np.asarray(jax.vmap(kinematics.joint_positions, in_axes=(None, 0, 0))(
        kin, motion_channels(skel35, motion), motion_root(skel35, motion)))
    for joint, (bone, end) in (("spine", ("upperback", "end")), ("neck_nose", ("upperneck", "end"))):
        assert np.allclose(kp.raw[:, H[joint]], project(scene["cam"], joints[:, kin.point_index(bone, end)]),
                           atol=0.01), joint


def test_project_noise_and_drop(project_cli, scene):
    a, b, c, n = (scene["dir"] / f"{name}.npz" for name in "abcn")
    assert _project(project_cli, scene, "h36m17", a, "--noise-px", "3", "--drop", "0.5", "--seed", "7") == 0
    assert _project(project_cli, scene, "h36m17", b, "--noise-px", "3", "--drop", "0.5", "--seed", "7") == 0
    assert _project(project_cli, scene, "h36m17", c) == 0
    assert _project(project_cli, scene, "h36m17", n, "--noise-px", "3", "--seed", "7") == 0
    ka, kb, clean, noisy = (read_h36m(p) for p in (a, b, c, n))
    assert np.array_equal(ka.raw, kb.raw, equal_nan=True)  # one seed, one file
    visible = np.isfinite(ka.raw[..., 0])
    assert 0.35 < 1 - visible.mean() < 0.65  # about half dropped
    assert np.array_equal(ka.confidence, visible.astype(float))
    assert noisy.mask.all() and np.array_equal(ka.raw[visible], noisy.raw[visible])  # the same noise
    resid = noisy.raw - clean.raw
    assert 2.5 < resid.std() < 3.5 and abs(resid.mean()) < 0.5


@pytest.mark.parametrize("extra,expected", [
    (["--drop", "1.5"], "expected a fraction between 0 and 1"),
    (["--noise-px", "-1"], "expected a finite number >= 0"),
    (["--format", "openpose"], "invalid choice"),
    (["--seed", "-3"], "seed -3 out of range"),
])
def test_project_bad_arguments(project_cli, scene, tmp_path, capsys, extra, expected):
    code = _project(project_cli, scene, "coco17", tmp_path / "o.json", *extra)
    err = capsys.readouterr().err.strip()
    assert code == 2 and "\n" not in err and err.startswith("hgp-ppl project: error:") and expected in err, err
    assert not (tmp_path / "o.json").exists()


def test_project_bad_files(project_cli, scene, tmp_path, capsys):
    bad = tmp_path / "cam.json"
    bad.write_text(json.dumps({"fx": 1}))
    assert _project(project_cli, scene, "coco17", tmp_path / "o.json", "--camera", str(bad)) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and f"{bad}: missing key 'fy'" in err, err
    assert _project(project_cli, scene, "h36m17", tmp_path / "o.json") == 2
    assert "name the file *.npz" in capsys.readouterr().err
    assert _project(project_cli, scene, "coco17", tmp_path / "o.json", "--frames", "100000:100002") == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "35_01.amc" in err and "100000" in err, err
    assert not (tmp_path / "o.json").exists()
