"""Forward kinematics against an independent NumPy reference of the Acclaim formula (docs/skeletons.md)."""

import jax
import numpy as np
import pytest

from hgp_ppl import MARKER_NAMES, kinematics, pose_layout


def Rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def Ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def Rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


ELEM = {"x": Rx, "y": Ry, "z": Rz}


def euler(values_deg, axes):
    """Rotations applied in the listed order: the first axis acts first."""
    R = np.eye(3)
    for v, a in zip(values_deg, axes):
        R = ELEM[a](np.deg2rad(v)) @ R
    return R


def reference_positions(skel, channels_by_bone, root_values):
    """R_b = R_p C_b M_b C_bᵀ, end_b = start_b + R_b d_b l_b (docs/skeletons.md), in mm."""
    mm = 25.4 / skel.length_unit
    order = skel.root_order
    t = np.array([root_values[order.index(c)] for c in ("tx", "ty", "tz")]) * mm
    rot_ch = [c for c in order if c.startswith("r")]
    Mr = euler([root_values[order.index(c)] for c in rot_ch], [c[1] for c in rot_ch])
    Cr = euler(skel.root_orientation, skel.root_axis_order.lower())
    R = {"root": Cr @ Mr @ Cr.T}
    end = {"root": t + np.asarray(skel.root_position) * mm}
    for b in skel.bones:
        C = euler(b.axis, b.axis_order.lower())
        M = euler(channels_by_bone.get(b.name, ()), [d[1] for d in b.dofs])
        R[b.name] = R[b.parent] @ C @ M @ C.T
        end[b.name] = end[b.parent] + R[b.name] @ (np.asarray(b.direction) * b.length * mm)
    return end


def reference_markers(skel, channels_by_bone, root_values):
    end = reference_positions(skel, channels_by_bone, root_values)
    out = []
    for _, bone, which in kinematics.MARKERS:
        out.append(end[bone] if which == "end" else end[skel.bone(bone).parent])
    return np.array(out)


def split_channels(skel, vector):
    out, i = {}, 0
    for b in skel.bones:
        out[b.name] = vector[i : i + len(b.dofs)]
        i += len(b.dofs)
    return out


@pytest.fixture(scope="module")
def kin(skel35):
    return kinematics.build(skel35)


@pytest.fixture(scope="module")
def kin_markers(skel35):
    return kinematics.build_markers(skel35)


def test_markers_match_numpy_reference_on_real_frames(skel35, walk35, kin_markers):
    f = jax.jit(jax.vmap(kinematics.markers, in_axes=(None, 0, 0)))
    got = np.asarray(f(kin_markers, walk35.channels[:10], walk35.root[:10]))
    for i in range(10):
        ref = reference_markers(skel35, split_channels(skel35, walk35.channels[i]), walk35.root[i])
        np.testing.assert_allclose(got[i], ref, atol=0.05)  # float32, metres-scale values


def test_markers_match_reference_on_random_poses(skel35, kin_markers):
    rng = np.random.default_rng(0)
    chans = rng.uniform(-90, 90, size=(5, kin_markers.num_channels))
    roots = np.concatenate([rng.uniform(-20, 20, (5, 3)), rng.uniform(-180, 180, (5, 3))], axis=1)
    f = jax.jit(jax.vmap(kinematics.markers, in_axes=(None, 0, 0)))
    got = np.asarray(f(kin_markers, chans, roots))
    for i in range(5):
        ref = reference_markers(skel35, split_channels(skel35, chans[i]), roots[i])
        np.testing.assert_allclose(got[i], ref, atol=0.05)


def test_bone_lengths_preserved_under_any_pose(skel35, kin):
    rng = np.random.default_rng(1)
    chans = rng.uniform(-180, 180, size=(8, kin.num_channels))
    pos = np.asarray(jax.vmap(kinematics.joint_positions, in_axes=(None, 0))(kin, chans))
    mm = skel35.mm_per_unit
    for i, name in enumerate(kin.bone_names):
        start = pos[:, kin.parents[i] + 1]
        length = np.linalg.norm(pos[:, i + 1] - start, axis=1)
        np.testing.assert_allclose(length, skel35.bone(name).length * mm, rtol=1e-4, atol=1e-3)


def test_zero_pose_gives_rest_directions(skel35, kin):
    pos = np.asarray(kinematics.joint_positions(kin, np.zeros(kin.num_channels)))
    for i, name in enumerate(kin.bone_names):
        b = skel35.bone(name)
        vec = pos[i + 1] - pos[kin.parents[i] + 1]
        np.testing.assert_allclose(vec, np.asarray(b.direction) * b.length * skel35.mm_per_unit, atol=1e-3)


def test_root_rotation_rotates_all_markers(skel35, kin_markers):
    rng = np.random.default_rng(2)
    chans = rng.uniform(-40, 40, size=kin_markers.num_channels)
    still = np.asarray(kinematics.markers(kin_markers, chans, np.zeros(6)))
    angle = 37.0
    turned = np.asarray(kinematics.markers(kin_markers, chans, np.array([0, 0, 0, 0, angle, 0.0])))
    np.testing.assert_allclose(turned, still @ Ry(np.deg2rad(angle)).T, atol=1e-3)
    shifted = np.asarray(kinematics.markers(kin_markers, chans, np.array([1.0, 2.0, 3.0, 0, 0, 0])))
    np.testing.assert_allclose(shifted - still, np.tile([1, 2, 3], (15, 1)) * skel35.mm_per_unit, atol=1e-3)


def test_walk_frame_looks_like_a_standing_person(walk35, kin_markers):
    m = np.asarray(kinematics.markers(kin_markers, walk35.channels[0], walk35.root[0]))
    y = dict(zip(MARKER_NAMES, m[:, 1]))
    assert min(y["lfoot"], y["rfoot"]) < 150  # ankles near the floor (y = 0)
    assert y["head"] > y["neck"] > y["pelvis"] > y["lknee"] > y["lfoot"]
    assert 1500 < y["head"] < 1900


def test_pose_layout_is_the_50d_of_spec(skel35):
    layout = pose_layout(skel35)
    assert layout.dim == 50
    sizes = {k: len(v) for k, v in layout.leaves.items()}
    assert sizes == {"left_leg": 7, "right_leg": 7, "abdomen": 9, "head": 9, "left_arm": 9, "right_arm": 9}
    assert not any(n.split(".")[0] in ("lfingers", "lthumb", "rfingers", "rthumb") for n in layout.channel_names)
    assert layout.channel_names[:4] == ("lfemur.rx", "lfemur.ry", "lfemur.rz", "ltibia.rx")


def test_pose_round_trips_through_channels(walk35):
    layout = walk35.layout
    chans = np.asarray(layout.to_channels(walk35.poses))
    idx = np.asarray(layout.kinematic_index)
    np.testing.assert_allclose(chans[:, idx], walk35.poses)
    others = np.setdiff1d(np.arange(chans.shape[1]), idx)
    assert np.all(chans[:, others] == 0)


def test_markers_moved_by_each_leaf(skel35):
    from hgp_ppl.pose import LEAF_BONES, markers_moved_by

    moved = markers_moved_by(LEAF_BONES, skel35)
    assert set(moved["right_arm"]) == {"rshoulder", "relbow", "rwrist"}
    assert set(moved["left_leg"]) == {"lknee", "lfoot"}
    assert "head" in moved["head"] and "neck" not in moved["head"]
    assert {"neck", "head", "lshoulder", "rwrist"} <= set(moved["abdomen"])
