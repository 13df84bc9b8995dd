"""The BVH writer: files of trial 35_01 and of 50-D poses read back by the
project's reader (:mod:`hgp_ppl.bvh`) and by an independent one (``bvhio``,
PyPI), against the library's kinematics; the Euler conversion; bad input.

Point correspondence: the BVH joint of ASF bone ``b`` sits at the bone's start,
so the end of ``b`` (row ``1 + i`` of :func:`hgp_ppl.kinematics.joint_positions`)
is its first child's joint or, for a leaf, ``"b End Site"``; the root is row 0.
"""

from __future__ import annotations

import math
import os
import warnings

import jax
import numpy as np
import pytest

from hgp_ppl.acclaim import parse_asf
from hgp_ppl.bvh import bvh_positions, parse_bvh
from hgp_ppl.bvh_writer import (
    JOINT_CHANNELS,
    ROOT_CHANNELS,
    euler_zyx,
    heading_rotations,
    joint_order,
    write_bvh,
    write_bvh_poses,
    write_trial_bvh,
)
from hgp_ppl.errors import DataError
from hgp_ppl.kinematics import MARKERS, build, build_markers, joint_positions, markers
from hgp_ppl.pose import pose_layout

FRAMES = 20


def _ends(skeleton, names):
    """For kinematics rows 0..B: the BVH joint name holding that point."""
    out = ["root"]
    for bone in skeleton.bones:
        kids = [b.name for b in skeleton.bones if b.parent == bone.name]
        out.append(kids[0] if kids else f"{bone.name} End Site")
    assert set(out) <= set(names)
    return out


def _library_points(skeleton, channels, root=None):
    kin = build(skeleton)
    if root is None:
        return np.asarray(jax.vmap(joint_positions, in_axes=(None, 0))(kin, channels), dtype=np.float64)
    return np.asarray(jax.vmap(joint_positions, in_axes=(None, 0, 0))(kin, channels, root), dtype=np.float64)


# ---------------------------------------------------------------- the independent reader


def _bvhio_points(path):
    """Every joint's and End Site's world position (frames, points, 3) and the
    names, from bvhio's parse (its own Euler -> quaternion conversion) and a
    small quaternion FK of ours; also bvhio's own hierarchy FK for the joints."""
    with warnings.catch_warnings():  # bvhio's own "import glm" warns that PyGLM will deprecate it
        warnings.simplefilter("ignore", PendingDeprecationWarning)
        import bvhio  # the dev extra installs it (pyproject.toml)
    from pyglm import glm  # bvhio's vector library

    container = bvhio.readAsBvh(os.fspath(path))
    names, points = [], []
    for joint, _, _ in container.Root.layout():
        names.append(joint.Name)
        if not joint.Children:
            names.append(f"{joint.Name} End Site")

    def walk(joint, f, p_parent, q_parent, row):
        key = joint.Keyframes[f]  # position: OFFSET overwritten by the position channels
        p = p_parent + q_parent * key.Position
        q = q_parent * key.Rotation
        row.append(p)
        if not joint.Children:
            row.append(p + q * joint.EndSite)
        for child in joint.Children:
            walk(child, f, p, q, row)
        return row

    for f in range(container.FrameCount):
        row = walk(container.Root, f, glm.vec3(0.0), glm.quat(), [])
        points.append([[v.x, v.y, v.z] for v in row])
    ours = np.asarray(points, dtype=np.float64)

    hierarchy = bvhio.readAsHierarchy(os.fspath(path))
    theirs = []
    for f in range(container.FrameCount):
        hierarchy.loadPose(f)
        theirs.append([[*j.PositionWorld] for j, _, _ in hierarchy.layout()])
    return names, ours, np.asarray(theirs, dtype=np.float64), container.FrameTime


# ---------------------------------------------------------------- 35_01


@pytest.fixture(scope="module")
def walk_file(tmp_path_factory, walk35):
    path = tmp_path_factory.mktemp("bvh") / "35_01.bvh"
    write_bvh(path, walk35.skeleton, walk35.channels[:FRAMES], walk35.root[:FRAMES], fps=30)
    expected = _library_points(walk35.skeleton, walk35.channels[:FRAMES], walk35.root[:FRAMES])
    return path, expected


def test_round_trip_through_the_project_reader(walk_file, walk35):
    path, expected = walk_file
    bvh = parse_bvh(path)
    assert bvh.frame_count == FRAMES and bvh.frame_time == pytest.approx(1 / 30)
    rows = [bvh.index(n) for n in _ends(walk35.skeleton, bvh.joint_names)]
    got = bvh_positions(bvh, mm_per_unit=1.0)[:, rows]
    assert np.abs(got - expected).max() < 1.0
    assert np.abs(got - expected).max() < 0.01  # in fact float32 rounding of the kinematics only
    # the walk moves: the root goes somewhere and turns
    assert np.ptp(got[:, 0, 2]) > 100


def test_round_trip_through_bvhio(walk_file, walk35):
    path, expected = walk_file
    names, ours, theirs, frame_time = _bvhio_points(path)
    assert frame_time == pytest.approx(1 / 30)
    rows = [names.index(n) for n in _ends(walk35.skeleton, names)]
    assert np.abs(ours[:, rows] - expected).max() < 1.0
    joints = [n for n in names if not n.endswith("End Site")]
    assert np.abs(theirs - ours[:, [names.index(n) for n in joints]]).max() < 1e-2
    assert tuple(joints) == joint_order(walk35.skeleton)


def test_hierarchy_names_channels_offsets(walk_file, skel35):
    path, _ = walk_file
    bvh = parse_bvh(path)
    real = [j for j in bvh.joints if not j.end_site]
    assert [j.name for j in real] == ["root", *[n for n in joint_order(skel35)[1:]]]
    assert sorted(j.name for j in real[1:]) == sorted(skel35.bone_names)
    assert real[0].channels == ROOT_CHANNELS and real[0].offset == (0, 0, 0)
    assert all(j.channels == JOINT_CHANNELS for j in real[1:])
    assert bvh.num_channels == 6 + 3 * len(skel35.bones)
    for j in bvh.joints[1:]:
        parent = bvh.joints[j.parent].name
        bone = j.name.removesuffix(" End Site") if j.end_site else parent
        want = np.zeros(3) if bone == "root" else (
            np.asarray(skel35.bone(bone).direction) * skel35.bone(bone).length * skel35.mm_per_unit)
        np.testing.assert_allclose(j.offset, want, atol=1e-5)
    leaves = {b.name for b in skel35.bones} - {b.parent for b in skel35.bones}
    assert {j.name.removesuffix(" End Site") for j in bvh.joints if j.end_site} == leaves
    text = path.read_text()
    assert "\r" not in text and text.endswith("\n")


def test_trial_frame_rate_from_frame_numbers(tmp_path, walk35, data_dir):
    from hgp_ppl import load_trial

    out = write_trial_bvh(tmp_path / "t.bvh", walk35)  # AMC frames 1, 5, 9, ...: 30 fps
    assert parse_bvh(out).frame_time == pytest.approx(4 / 120)
    uneven = load_trial("35_01", [1, 2, 4], data_dir=data_dir)
    with pytest.raises(DataError, match="unevenly spaced"):
        write_trial_bvh(tmp_path / "u.bvh", uneven)
    assert not (tmp_path / "u.bvh").exists()


# ---------------------------------------------------------------- poses at a root and heading


def test_poses_at_root_position_and_heading(tmp_path, walk35, skel35):
    layout = pose_layout(skel35)
    poses = walk35.poses[:FRAMES]
    t = np.linspace(0, 1, FRAMES)
    root_mm = np.stack([1500 * t - 300, 900 + 20 * np.sin(6 * t), -800 * t], axis=1)
    headings = np.linspace(-2.5 * math.pi, 1.5 * math.pi, FRAMES)  # several turns, through ±180°
    path = write_bvh_poses(tmp_path / "est.bvh", (skel35, layout), poses, root_mm, headings, fps=25)

    kin15 = build_markers(skel35)
    zero = np.asarray(jax.vmap(markers, in_axes=(None, 0))(kin15, layout.to_channels(poses)), dtype=np.float64)
    offset = np.asarray(skel35.root_position) * skel35.mm_per_unit
    Ry = heading_rotations(headings)
    expected = root_mm[:, None] + np.einsum("fij,fmj->fmi", Ry, zero - offset)

    def rows(names):
        return [names.index("root" if bone == "root" else (bone if end == "start" else f"{bone} End Site"))
                for _, bone, end in MARKERS]

    bvh = parse_bvh(path)
    assert bvh.frame_time == pytest.approx(1 / 25)
    got = bvh_positions(bvh, mm_per_unit=1.0)[:, rows(list(bvh.joint_names))]
    assert np.abs(got - expected).max() < 1.0
    names, ours, _, _ = _bvhio_points(path)
    assert np.abs(ours[:, rows(names)] - expected).max() < 1.0
    # heading h faces +z towards (sin h, 0, cos h); the root angles never jump a turn between frames
    root_angles = bvh.motion[:, 3:6]
    assert np.abs(np.diff(root_angles, axis=0)).max() < 90


def test_model_argument(tmp_path, skel35, walk35):
    class Model:  # what HGPLVM offers: .skeleton and .layout
        skeleton = skel35
        layout = pose_layout(skel35)

    a = write_bvh_poses(tmp_path / "a.bvh", Model(), walk35.poses[:2], fps=120)
    b = write_bvh_poses(tmp_path / "b.bvh", skel35, walk35.poses[:2], np.zeros((2, 3)), np.zeros(2), fps=120)
    assert a.read_text() == b.read_text()
    with pytest.raises(DataError, match="expected a model"):
        write_bvh_poses(tmp_path / "c.bvh", "35", walk35.poses[:2], fps=120)


# ---------------------------------------------------------------- a skeleton with every feature

ASF = """\
:version 1.10
:name odd
:units
  mass 1.0
  length 0.5
  angle rad
:root
  order TX TY TZ RZ RX RY
  axis ZXY
  position 1 2 3
  orientation 0.3 -0.2 0.5
:bonedata
  begin
     id 1
     name a
     direction 0.6 0.8 0
     length 3
     axis 0.4 0.1 -0.7 ZYX
     dof rz rx
  end
  begin
     id 2
     name b
     direction 0 0 1
     length 2
     axis -0.5 0.9 0.2 YXZ
     dof ry rx rz
  end
  begin
     id 3
     name c
     direction 1 0 0
     length 1.5
     axis 0.2 0.3 0.4 XYZ
  end
  begin
     id 4
     name d
     direction 0 -1 0
     length 2.5
     axis 1.0 0 0.3 XZY
     dof ry
  end
:hierarchy
  begin
    root a d
    a b c
  end
"""


def test_general_skeleton_axes_orders_radians(tmp_path):
    skel = parse_asf("odd.asf", ASF)
    rng = np.random.default_rng(0)
    F = 12
    channels = rng.uniform(-3.0, 3.0, (F, 6))  # radians, any size: through gimbal regions too
    channels[3, 0:2] = (math.pi / 2, -math.pi / 2)
    root = np.concatenate([rng.normal(0, 5, (F, 3)), rng.uniform(-3, 3, (F, 3))], axis=1)
    path = write_bvh(tmp_path / "odd.bvh", skel, channels, root, fps=60, decimals=8)
    expected = _library_points(skel, channels, root)
    bvh = parse_bvh(path)
    got = bvh_positions(bvh, mm_per_unit=1.0)[:, [bvh.index(n) for n in _ends(skel, bvh.joint_names)]]
    assert np.abs(got - expected).max() < 1e-2
    names, ours, _, _ = _bvhio_points(path)
    assert np.abs(ours[:, [names.index(n) for n in _ends(skel, names)]] - expected).max() < 1e-2
    # zero motion and zero root: the rest pose, every rotation channel 0
    rest = write_bvh(tmp_path / "rest.bvh", skel, np.zeros((1, 6)), np.zeros((1, 6)))
    motion = parse_bvh(rest).motion[0]
    np.testing.assert_allclose(motion[:3], np.asarray(skel.root_position) * skel.mm_per_unit, atol=1e-6)
    # the root orientation is conjugated away: C·I·Cᵀ = I
    np.testing.assert_allclose(motion[3:], 0, atol=1e-6)


def test_euler_zyx():
    rng = np.random.default_rng(1)
    q = rng.normal(size=(200, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    R = np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], 1)

    def compose(a):
        from hgp_ppl.bvh_writer import _elementary

        return _elementary(2, a[..., 0]) @ _elementary(1, a[..., 1]) @ _elementary(0, a[..., 2])

    a = euler_zyx(R)
    np.testing.assert_allclose(compose(a), R, atol=1e-12)
    assert np.all(np.abs(a[:, 1]) <= math.pi / 2 + 1e-12)
    near = euler_zyx(R, previous=a + 2 * math.pi * 3)  # whole turns are kept
    np.testing.assert_allclose(near, a + 6 * math.pi, atol=1e-9)
    lock = compose(np.array([[0.7, math.pi / 2, 0.2], [-0.4, -math.pi / 2, 1.1]]))
    np.testing.assert_allclose(compose(euler_zyx(lock)), lock, atol=1e-12)
    # a pitch sweep through +90°: the other Euler branch keeps it continuous
    sweep = np.linspace(0.5, 2.5, 40)
    Rs = compose(np.stack([0.3 + 0 * sweep, sweep, -0.2 + 0 * sweep], -1))
    prev, out = None, []
    for Rf in Rs:
        prev = euler_zyx(Rf, prev)
        out.append(prev)
    out = np.asarray(out)
    assert np.abs(np.diff(out, axis=0)).max() < 0.1
    np.testing.assert_allclose(out[:, 1], sweep, atol=1e-6)


# ---------------------------------------------------------------- bad input


def _one_line(err):
    assert "\n" not in str(err.value) and str(err.value)


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"channels": np.zeros((3, 55))}, r"channels must have shape \(frames, 56\)"),
        ({"channels": np.zeros(56)}, r"channels must have shape"),
        ({"channels": np.zeros((0, 56)), "root": np.zeros((0, 6))}, "no frames"),
        ({"channels": [["a"] * 56] * 3}, "array of numbers"),
        ({"root": np.zeros((2, 6))}, r"root must have shape \(3, 6\)"),
        ({"channels": np.where(np.eye(3, 56) > 0, np.nan, 0.0)}, r"non-finite value \(nan\) at index \(0, 0\)"),
        ({"root": np.full((3, 6), np.inf)}, "root holds a non-finite"),
        ({"root": None, "root_positions_mm": np.zeros((3, 2))}, "root_positions_mm must have shape"),
        ({"root": None, "root_rotations": np.ones((3, 3, 3))}, r"root_rotations\[0\] is not a rotation"),
        ({"root": None, "root_rotations": -np.broadcast_to(np.eye(3), (3, 3, 3))}, "not a rotation"),
        ({"root_positions_mm": np.zeros((3, 3))}, "either root"),
        ({"fps": 0}, "fps must be a positive"),
        ({"fps": float("nan")}, "fps must be a positive"),
        ({"fps": "fast"}, "fps must be a number"),
        ({"decimals": 1}, "decimals"),
    ],
)
def test_bad_input(tmp_path, skel35, change, match):
    target = tmp_path / "out.bvh"
    target.write_text("keep me")
    args = {"channels": np.zeros((3, 56)), "root": np.zeros((3, 6))}
    args.update(change)
    with pytest.raises(DataError, match=match) as err:
        write_bvh(target, skel35, args.pop("channels"), args.pop("root"), **args)
    _one_line(err)
    assert target.read_text() == "keep me"
    assert sorted(os.listdir(tmp_path)) == ["out.bvh"]


def test_bad_poses_and_paths(tmp_path, skel35):
    poses = np.zeros((2, 50))
    cases = [
        ({"poses": np.zeros((2, 49))}, r"poses must have shape \(frames, 50\)"),
        ({"headings": np.zeros(3)}, r"headings must have shape \(2,\)"),
        ({"headings": np.array([0.0, np.nan])}, "headings holds a non-finite"),
        ({"root_positions_mm": np.zeros((2, 3, 1))}, "root_positions_mm must have shape"),
        ({"path": tmp_path / "missing" / "x.bvh"}, "does not exist"),
        ({"path": tmp_path}, "is a directory"),
        ({"path": ""}, "empty path"),
    ]
    for change, match in cases:
        args = {"path": tmp_path / "p.bvh", "poses": poses, "root_positions_mm": None, "headings": None}
        args.update(change)
        with pytest.raises(DataError, match=match) as err:
            write_bvh_poses(args["path"], skel35, args["poses"], args["root_positions_mm"], args["headings"], fps=30)
        _one_line(err)
    assert not (tmp_path / "p.bvh").exists() and not (tmp_path / "missing").exists()
    # the output is checked like any other: never over an input
    asf = tmp_path / "in.asf"
    asf.write_text("x")
    with pytest.raises(DataError, match="same file as the input"):
        write_bvh_poses(asf, skel35, poses, fps=30, inputs=[asf], what="--bvh")
    assert asf.read_text() == "x"
    # make_parents creates the folder
    made = write_bvh_poses(tmp_path / "new" / "deep" / "p.bvh", skel35, poses, fps=30, make_parents=True)
    assert parse_bvh(made).frame_count == 2
