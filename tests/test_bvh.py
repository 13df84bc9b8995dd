"""The BVH reader: against the Acclaim reader on CMU trial 35_01, on small
synthetic files with closed-form positions, and on malformed input.

Conventions checked here (data README, "Excerpts converted from BVH"):

* BVH motion lines are counted here from 0 (``bvh.motion[k]``).  Line 0 is
  CMU's T-pose, so row k is AMC frame k (the README's 1-based "motion line k is
  AMC frame k - 1").
* Root: the ASF root ``position`` and the BVH ``Hips`` ``OFFSET`` are both
  (0, 0, 0), so in both readers the root sits at its recorded translation
  channels times mm per unit.  Each side is rendered with its own recorded root
  values (the BVH's are the AMC's rounded to 4 decimals).
* The CMU BVH release drops the length of ``thorax`` (``Neck`` and the
  shoulders sit at the thorax's start) and of ``lwrist``/``rwrist``
  (``*FingerBase`` and the thumbs sit at the wrist's start).
"""

from __future__ import annotations

import math

import jax
import numpy as np
import pytest

import hgp_ppl
from hgp_ppl.bvh import CMU_MM_PER_UNIT, bvh_positions, bvh_transforms, parse_bvh
from hgp_ppl.errors import DataError, ParseError
from hgp_ppl.kinematics import build, joint_positions

AMC_FRAMES = range(1, 12)  # AMC frames 1..11 = BVH rows 1..11 of 35_01_head.bvh

#: BVH joint -> (ASF bone, "start" | "end"): the point the joint sits at in the ASF.
POINT = {
    "Hips": ("root", "start"),
    "LHipJoint": ("lhipjoint", "start"),
    "LeftUpLeg": ("lfemur", "start"),
    "LeftLeg": ("ltibia", "start"),
    "LeftFoot": ("lfoot", "start"),
    "LeftToeBase": ("ltoes", "start"),
    "LeftToeBase End Site": ("ltoes", "end"),
    "RHipJoint": ("rhipjoint", "start"),
    "RightUpLeg": ("rfemur", "start"),
    "RightLeg": ("rtibia", "start"),
    "RightFoot": ("rfoot", "start"),
    "RightToeBase": ("rtoes", "start"),
    "RightToeBase End Site": ("rtoes", "end"),
    "LowerBack": ("lowerback", "start"),
    "Spine": ("upperback", "start"),
    "Spine1": ("thorax", "start"),
    "Neck": ("lowerneck", "start"),
    "Neck1": ("upperneck", "start"),
    "Head": ("head", "start"),
    "Head End Site": ("head", "end"),
    "LeftShoulder": ("lclavicle", "start"),
    "LeftArm": ("lhumerus", "start"),
    "LeftForeArm": ("lradius", "start"),
    "LeftHand": ("lwrist", "start"),
    "LeftFingerBase": ("lhand", "start"),
    "LeftHandIndex1": ("lfingers", "start"),
    "LeftHandIndex1 End Site": ("lfingers", "end"),
    "LThumb": ("lthumb", "start"),
    "LThumb End Site": ("lthumb", "end"),
    "RightShoulder": ("rclavicle", "start"),
    "RightArm": ("rhumerus", "start"),
    "RightForeArm": ("rradius", "start"),
    "RightHand": ("rwrist", "start"),
    "RightFingerBase": ("rhand", "start"),
    "RightHandIndex1": ("rfingers", "start"),
    "RightHandIndex1 End Site": ("rfingers", "end"),
    "RThumb": ("rthumb", "start"),
    "RThumb End Site": ("rthumb", "end"),
}
#: Joints at or below the thorax's start: identical in both readers.
LOWER = [
    "Hips", "LHipJoint", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase", "LeftToeBase End Site",
    "RHipJoint", "RightUpLeg", "RightLeg", "RightFoot", "RightToeBase", "RightToeBase End Site",
    "LowerBack", "Spine", "Spine1",
]
#: Above the thorax, up to the wrists: shifted by the rotated thorax vector only.
UPPER = [
    "Neck", "Neck1", "Head", "Head End Site",
    "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand",
    "RightShoulder", "RightArm", "RightForeArm", "RightHand",
]
#: Beyond the wrists: shifted by the thorax vector plus the rotated wrist vector.
HANDS = {
    "lwrist": ["LeftFingerBase", "LeftHandIndex1", "LeftHandIndex1 End Site", "LThumb", "LThumb End Site"],
    "rwrist": ["RightFingerBase", "RightHandIndex1", "RightHandIndex1 End Site", "RThumb", "RThumb End Site"],
}
#: BVH joints whose OFFSET is zero although the ASF bone ending there is not.
DROPPED = {"Neck": "thorax", "LeftShoulder": "thorax", "RightShoulder": "thorax",
           "LeftFingerBase": "lwrist", "LThumb": "lwrist", "RightFingerBase": "rwrist", "RThumb": "rwrist"}


# ---------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def bvh35(bvh_dir):
    return parse_bvh(bvh_dir / "35_01_head.bvh", mm_per_unit=CMU_MM_PER_UNIT)


@pytest.fixture(scope="module")
def acclaim35(data_dir):
    """(trial, kinematics, joint positions (11, 1 + bones, 3) in mm) of AMC frames 1..11."""
    trial = hgp_ppl.load_trial("35_01", AMC_FRAMES, data_dir=data_dir)
    kin = build(trial.skeleton)
    P = jax.vmap(lambda c, r: joint_positions(kin, c, r))(trial.channels, trial.root)
    return trial, kin, np.asarray(P, dtype=np.float64)


def _asf_point(kin, P, joint):
    bone, end = POINT[joint]
    return P[:, kin.point_index(bone, end)]


def _bone_vector_mm(kin, P, bone):
    """World vector of ``bone`` (end - start) per frame, from the Acclaim side."""
    return P[:, kin.point_index(bone, "end")] - P[:, kin.point_index(bone, "start")]


# ---------------------------------------------------------------- 35_01 against the Acclaim reader


def test_header_of_35_01_head(bvh35):
    assert bvh35.frame_count == 12 and bvh35.motion.shape == (12, 96)
    assert bvh35.frame_time == pytest.approx(0.0083333)  # 120 Hz, consecutive frames
    assert len(bvh35.joints) == 38 and sum(j.end_site for j in bvh35.joints) == 7
    assert set(bvh35.joint_names) == set(POINT)
    hips = bvh35.joint("Hips")
    assert hips.parent == -1 and hips.first_channel == 0
    assert hips.channels == ("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation")
    assert bvh35.joint("LeftUpLeg").channels == ("Zrotation", "Yrotation", "Xrotation")
    assert bvh35.column("LeftUpLeg", "Xrotation") == 11
    assert bvh35.joint_names[bvh35.joint("LeftLeg").parent] == "LeftUpLeg"
    assert bvh35.mm_per_unit == pytest.approx(25.4 / 0.45)


def test_offsets_are_the_asf_bone_vectors_except_dropped_ones(bvh35, skel35):
    """Each BVH OFFSET is the vector of the ASF bone ending at that joint;
    thorax and the wrists are dropped (zero offsets)."""
    for j in bvh35.joints:
        if j.parent < 0:
            continue
        bone, end = POINT[j.name]
        if end == "end":
            ending = bone
        else:
            ending = skel35.bone(bone).parent if bone != "root" else "root"
        if j.name in DROPPED:
            assert DROPPED[j.name] == ending
            assert j.offset == (0.0, 0.0, 0.0), j.name
            assert skel35.bone(ending).length > 1.7
            continue
        if ending == "root":  # LHipJoint, RHipJoint, LowerBack start at the root
            assert j.offset == (0.0, 0.0, 0.0), j.name
            continue
        b = skel35.bone(ending)
        np.testing.assert_allclose(j.offset, np.asarray(b.direction) * b.length, atol=2e-5, err_msg=j.name)


def test_root_convention(bvh35, acclaim35, skel35):
    """Both roots have a zero offset, and the BVH root channels are the AMC root
    values (tx ty tz, then rz ry rx) rounded to 4 decimals."""
    trial, _kin, P = acclaim35
    assert skel35.root_position == (0.0, 0.0, 0.0) and skel35.root_orientation == (0.0, 0.0, 0.0)
    assert skel35.root_order == ("tx", "ty", "tz", "rx", "ry", "rz")
    assert bvh35.joint("Hips").offset == (0.0, 0.0, 0.0)
    rows = np.asarray(AMC_FRAMES)
    np.testing.assert_allclose(bvh35.motion[rows, 0:3], trial.root[:, 0:3], atol=5.1e-5)
    np.testing.assert_allclose(bvh35.motion[rows, 3:6], trial.root[:, [5, 4, 3]], atol=5.1e-5)
    # the root joint sits at the recorded translation in both readers
    Q = bvh_positions(bvh35, rows)
    np.testing.assert_allclose(P[:, 0], trial.root[:, :3] * skel35.mm_per_unit, atol=1e-3)
    np.testing.assert_allclose(Q[:, bvh35.index("Hips")], bvh35.motion[rows, :3] * CMU_MM_PER_UNIT, atol=1e-9)


def test_legs_and_spine_agree_with_acclaim(bvh35, acclaim35):
    """Every joint up to the thorax's start: the two readers agree to 0.05 mm
    (measured: about 0.003 mm, the 4-decimal rounding of the BVH)."""
    _trial, kin, P = acclaim35
    Q = bvh_positions(bvh35, np.asarray(AMC_FRAMES))
    worst = {j: float(np.linalg.norm(_asf_point(kin, P, j) - Q[:, bvh35.index(j)], axis=-1).max()) for j in LOWER}
    assert max(worst.values()) < 0.05, worst


def test_line_zero_is_the_t_pose(bvh35, acclaim35):
    """Shifting the alignment by one line breaks the agreement: row k is AMC frame k."""
    _trial, kin, P = acclaim35
    foot = _asf_point(kin, P, "LeftFoot")  # AMC frames 1..11
    for rows, amc in ((np.arange(0, 11), slice(0, 11)), (np.arange(2, 12), slice(0, 10))):
        Q = bvh_positions(bvh35, rows)
        d = np.linalg.norm(foot[amc] - Q[:, bvh35.index("LeftFoot")], axis=-1)
        assert d.max() > 5.0
    # the T-pose line: rotations are whole degrees, the legs straightened
    assert np.array_equal(bvh35.motion[0, 6:], np.round(bvh35.motion[0, 6:]))


def test_above_thorax_displaced_by_rotated_thorax_vector(bvh35, acclaim35, skel35):
    """Everything above the thorax, up to the wrists, is the Acclaim position
    minus the thorax's world vector (length 2.058 units = 116.1 mm for 35)."""
    _trial, kin, P = acclaim35
    Q = bvh_positions(bvh35, np.asarray(AMC_FRAMES))
    thorax = _bone_vector_mm(kin, P, "thorax")  # (11, 3)
    length_mm = skel35.bone("thorax").length * skel35.mm_per_unit
    np.testing.assert_allclose(np.linalg.norm(thorax, axis=-1), length_mm, atol=1e-3)
    assert 110.0 < length_mm < 120.0
    for j in UPPER:
        shift = _asf_point(kin, P, j) - Q[:, bvh35.index(j)]
        err = np.linalg.norm(shift - thorax, axis=-1).max()
        assert err < 0.05, (j, err)


def test_hands_also_lose_the_wrist_bone(bvh35, acclaim35):
    _trial, kin, P = acclaim35
    Q = bvh_positions(bvh35, np.asarray(AMC_FRAMES))
    thorax = _bone_vector_mm(kin, P, "thorax")
    for wrist, joints in HANDS.items():
        shift_expected = thorax + _bone_vector_mm(kin, P, wrist)
        for j in joints:
            err = np.linalg.norm(_asf_point(kin, P, j) - Q[:, bvh35.index(j)] - shift_expected, axis=-1).max()
            assert err < 0.05, (j, err)


EXCERPTS = [  # BVH excerpt, trial, BVH rows, AMC frame numbers (BVH line n = AMC frame n - 1)
    ("08_11_f2-374_every4.bvh", "08_11", range(94), range(1, 374, 4)),
    ("86_07_f2021-2300_every4.bvh", "86_07", range(70), range(2020, 2300, 4)),
    ("91_26_f1281-1520_every4.bvh", "91_26", range(60), range(1280, 1520, 4)),
    ("143_25_f203-362_every2.bvh", "143_25", range(80), range(202, 362, 2)),
]


@pytest.mark.parametrize("bvh_name, trial_id, rows, frames", EXCERPTS, ids=[e[1] for e in EXCERPTS])
def test_converted_excerpts_match_their_bvh(bvh_dir, data_dir, bvh_name, trial_id, rows, frames):
    """The AMC excerpts converted from BVH reproduce the BVH legs (README claim)."""
    bvh = parse_bvh(bvh_dir / bvh_name, mm_per_unit=CMU_MM_PER_UNIT)
    start, stop = (int(n) for n in bvh_name.split("_f")[1].split("_")[0].split("-"))
    assert bvh.frame_count == len(range(start, stop + 1, 2 if "every2" in bvh_name else 4))
    trial = hgp_ppl.load_trial(trial_id, frames, data_dir=data_dir)
    kin = build(trial.skeleton)
    P = np.asarray(jax.vmap(lambda c, r: joint_positions(kin, c, r))(trial.channels, trial.root))
    Q = bvh_positions(bvh, np.asarray(rows))
    for j in ["LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase", "RightUpLeg", "RightLeg", "RightFoot", "Spine1"]:
        err = np.linalg.norm(_asf_point(kin, P, j) - Q[:, bvh.index(j)], axis=-1).max()
        assert err < 0.05, (j, err)


# ---------------------------------------------------------------- synthetic files, closed form


def _chain(channels_root="Xposition Yposition Zposition Zrotation Yrotation Xrotation",
           channels_b="Zrotation Yrotation Xrotation", lines=("0 0 0 0 0 0 0 0 0",), offset_b="1 0 0"):
    n_root, n_b = len(channels_root.split()), len(channels_b.split())
    return (
        "HIERARCHY\n"
        "ROOT A\n{\n"
        "  OFFSET 0 0 0\n"
        f"  CHANNELS {n_root} {channels_root}\n"
        "  JOINT B\n  {\n"
        f"    OFFSET {offset_b}\n"
        f"    CHANNELS {n_b} {channels_b}\n"
        "    End Site\n    {\n      OFFSET 1 0 0\n    }\n"
        "  }\n}\n"
        "MOTION\n"
        f"Frames: {len(lines)}\n"
        "Frame Time: 0.0333333\n" + "".join(line + "\n" for line in lines)
    )


def test_two_joint_chain_rotated_90_about_z():
    bvh = parse_bvh("chain.bvh", text=_chain(lines=(
        "0 0 0 0 0 0 0 0 0",
        "0 0 0 90 0 0 0 0 0",      # root 90 about z: chain along +y
        "0 0 0 90 0 0 90 0 0",     # and B 90 more: the end site turns to -x
        "5 -1 2 0 0 0 0 0 0",      # translation only
    )))
    assert bvh.joint_names == ("A", "B", "B End Site") and bvh.parents == (-1, 0, 1)
    P = bvh_positions(bvh)
    np.testing.assert_allclose(P[0], [[0, 0, 0], [1, 0, 0], [2, 0, 0]], atol=1e-12)
    np.testing.assert_allclose(P[1], [[0, 0, 0], [0, 1, 0], [0, 2, 0]], atol=1e-12)
    np.testing.assert_allclose(P[2], [[0, 0, 0], [0, 1, 0], [-1, 1, 0]], atol=1e-12)
    np.testing.assert_allclose(P[3], [[5, -1, 2], [6, -1, 2], [7, -1, 2]], atol=1e-12)


def test_right_handed_elementary_rotations():
    # root rotation 90 about each axis, chain offset (1 0 0) / (0 1 0)
    for channels, offset, angle, expected in [
        ("Yrotation", "1 0 0", 90, [0, 0, -1]),
        ("Xrotation", "0 1 0", 90, [0, 0, 1]),
        ("Zrotation", "1 0 0", 90, [0, 1, 0]),
        ("Yrotation", "0 0 1", 90, [1, 0, 0]),
        ("Zrotation", "1 0 0", -30, [math.cos(math.radians(30)), -0.5, 0]),
    ]:
        text = _chain(channels_root=channels, channels_b="Zrotation", offset_b=offset, lines=(f"{angle} 0",))
        P = bvh_positions(parse_bvh("axes.bvh", text=text))
        np.testing.assert_allclose(P[0, 1], expected, atol=1e-12, err_msg=channels)


def test_channels_apply_in_listed_order_as_intrinsic_rotations():
    """'Zrotation Xrotation' means R = Rz·Rx: on (0, 1, 0), Rx(90) gives
    (0, 0, 1) and Rz(90) leaves it; the other order would give (-1, 0, 0)."""
    zx = parse_bvh("zx.bvh", text=_chain(channels_root="Zrotation Xrotation", channels_b="Zrotation",
                                         offset_b="0 1 0", lines=("90 90 0",)))
    xz = parse_bvh("xz.bvh", text=_chain(channels_root="Xrotation Zrotation", channels_b="Zrotation",
                                         offset_b="0 1 0", lines=("90 90 0",)))
    np.testing.assert_allclose(bvh_positions(zx)[0, 1], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(bvh_positions(xz)[0, 1], [-1, 0, 0], atol=1e-12)
    _P, R = bvh_transforms(zx)
    c = np.cos(np.pi / 2)
    Rz = np.array([[c, -1, 0], [1, c, 0], [0, 0, 1]])
    Rx = np.array([[1, 0, 0], [0, c, -1], [0, 1, c]])
    np.testing.assert_allclose(R[0, 0], Rz @ Rx, atol=1e-12)


def test_position_channels_of_a_non_root_joint_are_in_the_parent_frame():
    text = _chain(channels_root="Zrotation", channels_b="Xposition Zrotation", lines=("90 0.5 0",))
    P = bvh_positions(parse_bvh("slide.bvh", text=text))
    # B at R_A·(offset + (0.5, 0, 0)) = Rz(90)·(1.5, 0, 0)
    np.testing.assert_allclose(P[0, 1], [0, 1.5, 0], atol=1e-12)
    np.testing.assert_allclose(P[0, 2], [0, 2.5, 0], atol=1e-12)


def test_units_and_frame_rows():
    text = _chain(lines=("1 0 0 0 0 0 0 0 0", "2 0 0 0 0 0 0 0 0"))
    plain = parse_bvh("u.bvh", text=text)
    assert plain.mm_per_unit == 1.0
    scaled = parse_bvh("u.bvh", text=text, mm_per_unit=CMU_MM_PER_UNIT)
    np.testing.assert_allclose(bvh_positions(scaled), bvh_positions(plain) * CMU_MM_PER_UNIT)
    np.testing.assert_allclose(bvh_positions(plain, mm_per_unit=10.0), bvh_positions(plain) * 10.0)
    np.testing.assert_allclose(bvh_positions(plain.with_units(2.0)), bvh_positions(plain) * 2.0)
    np.testing.assert_allclose(bvh_positions(plain, [1])[0, 0], [2, 0, 0])
    assert bvh_positions(plain, []).shape == (0, 3, 3)
    with pytest.raises(DataError):
        bvh_positions(plain, [2])
    with pytest.raises(ValueError):
        parse_bvh("u.bvh", text=text, mm_per_unit=0.0)


def test_zero_frames():
    bvh = parse_bvh("z.bvh", text=_chain(lines=()))
    assert bvh.frame_count == 0 and bvh.motion.shape == (0, 9)
    assert bvh_positions(bvh).shape == (0, 3, 3)


def test_line_endings_tabs_trailing_spaces_case_and_braces_on_the_same_line(bvh_dir):
    base = _chain(lines=("0 0 0 90 0 0 90 0 0", "1 2 3 4 5 6 7 8 9"))
    want = parse_bvh("base.bvh", text=base)
    variants = [
        base.replace("\n", "\r\n"),
        base.replace("\n", "\r"),
        base.replace("\n", " \t \n").replace("  ", "\t"),
        base.replace("ROOT A\n{", "ROOT A {").replace("End Site\n    {", "End Site {"),
        base.replace("OFFSET", "offset").replace("Zrotation", "ZROTATION").replace("End Site", "End site"),
        "\ufeff\n\n" + base + "\n\n\n",
        base.replace("Frames: 2", "Frames:2").replace("Frame Time: 0.0333333", "Frame Time:\t.0333333"),
        base.encode("utf-8"),
    ]
    for i, text in enumerate(variants):
        got = parse_bvh("v.bvh", text=text)
        shape = lambda b: [(j.name, j.parent, j.offset, j.channels, j.first_channel, j.end_site) for j in b.joints]
        assert shape(got) == shape(want), i
        assert got.frame_time == want.frame_time
        np.testing.assert_array_equal(got.motion, want.motion)
        np.testing.assert_allclose(bvh_positions(got), bvh_positions(want), err_msg=str(i))
    real = (bvh_dir / "35_01_head.bvh").read_bytes().decode("ascii")
    a = parse_bvh("lf", text=real)
    b = parse_bvh("crlf", text=real.replace("\n", "\r\n"))
    np.testing.assert_array_equal(a.motion, b.motion)
    assert a.joints == b.joints


def test_all_excerpts_parse_with_the_same_hierarchy(bvh_dir, bvh35):
    for path in sorted(bvh_dir.glob("*.bvh")):
        bvh = parse_bvh(path)
        assert bvh.joint_names == bvh35.joint_names, path.name
        assert bvh.channel_names == bvh35.channel_names
        assert np.isfinite(bvh.motion).all()


# ---------------------------------------------------------------- malformed input

GOOD = _chain(lines=("0 0 0 0 0 0 0 0 0", "1 1 1 1 1 1 1 1 1"))
#   1 HIERARCHY          8 OFFSET 1 0 0 (B)    15 }
#   2 ROOT A             9 CHANNELS 3 ...      16 MOTION
#   3 {                 10 End Site            17 Frames: 2
#   4 OFFSET 0 0 0      11 {                   18 Frame Time: 0.0333333
#   5 CHANNELS 6 ...    12 OFFSET 1 0 0        19, 20 motion lines
#   6 JOINT B           13 }
#   7 {                 14 }


def _lines_of(text):
    return text.split("\n")


def _edit(line_no, new, text=GOOD):
    lines = _lines_of(text)
    if new is None:
        del lines[line_no - 1]
    else:
        lines[line_no - 1] = new
    return "\n".join(lines)


def test_good_text_is_good():
    assert parse_bvh("good.bvh", text=GOOD).frame_count == 2
    lines = _lines_of(GOOD)
    assert (lines[15], lines[16], lines[19]) == ("MOTION", "Frames: 2", "1 1 1 1 1 1 1 1 1")


@pytest.mark.parametrize(
    "text, line, words",
    [
        ("", None, "HIERARCHY"),
        ("\n  \n", None, "HIERARCHY"),
        (_edit(1, "HIERARCHIE"), 1, "HIERARCHY"),
        (_edit(1, None), 1, "HIERARCHY"),
        ("\n".join(_lines_of(GOOD)[:15]), None, "missing MOTION"),
        (_edit(19, "0 0 0 0 0 0 0 0"), 19, "expected 9 values"),
        (_edit(20, "1 1 1 1 1 1 1 1 1 1"), 20, "expected 9 values"),
        (_edit(20, "1 1 1 1 x 1 1 1 1"), 20, "A.Yrotation"),
        (_edit(20, "1 1 1 1 nan 1 1 1 1"), 20, "number"),
        (_edit(20, "1 1 1 1 1e999 1 1 1 1"), 20, "finite"),
        (_edit(19, "JOINT C D E F G H I J"), 19, "number"),
        (_edit(4, "  OFFSET 0 zero 0"), 4, "number for OFFSET"),
        (_edit(4, "  OFFSET 0 0"), 4, "OFFSET X Y Z"),
        (_edit(13, None), 15, "'}' closing joint 'A'"),  # End Site's brace missing
        (_edit(15, None), 15, "'}' closing joint 'A'"),
        (_edit(14, "  }\n}"), 16, "unbalanced"),
        (_edit(3, None), 3, "'{'"),
        (_edit(9, "    CHANNELS 3 Zrotation Yrotation Wrotation"), 9, "unknown channel name 'Wrotation'"),
        (_edit(9, "    CHANNELS 3 Zrotation Yrotation"), 9, "lists 2"),
        (_edit(9, "    CHANNELS three Zrotation Yrotation Xrotation"), 9, "whole number"),
        (_edit(9, "    CHANNELS 3 Zrotation Zrotation Xrotation"), 9, "twice"),
        (_edit(17, "Frames: 3"), 17, "2 motion line"),
        (_edit(17, "Frames: 1"), 20, "more motion lines"),
        (_edit(17, "Frames: two"), 17, "whole number"),
        (_edit(17, "Frame: 2"), 17, "Frames: N"),
        (_edit(18, "Frame Time: soon"), 18, "Frame Time"),
        (_edit(18, "Frame Time: 0"), 18, "positive"),
        (_edit(18, None), 18, "Frame Time"),
        (_edit(6, "  JOINT A"), 6, "defined twice"),
        (_edit(6, "  JOINT"), 6, "JOINT NAME"),
        (_edit(6, "  JOINT B C"), 6, "JOINT NAME"),
        (_edit(2, "JOINT A"), 2, "ROOT"),
        (_edit(8, "    FOO 1 0 0"), 8, "unknown keyword 'FOO'"),
        (_edit(8, None), 9, "OFFSET"),
        (_edit(9, None), 9, "CHANNELS"),
        (_edit(12, None), 12, "OFFSET"),
        (_edit(12, "      CHANNELS 1 Xrotation"), 12, "no channels"),
        (_edit(10, "    End"), 10, "End Site"),
        (_edit(16, "MOTION 2"), 16, "MOTION"),
        (_edit(16, "HIERARCHY"), 16, "second"),
    ],
)
def test_malformed_bvh_raises_parse_error_with_line(text, line, words):
    with pytest.raises(ParseError) as info:
        parse_bvh("bad/file.bvh", text=text)
    err = info.value
    assert err.path == "bad/file.bvh" and err.line == line, str(err)
    assert words in err.message, str(err)
    assert str(err).startswith("bad/file.bvh:" if line is None else f"bad/file.bvh:{line}: ")


def test_unreadable_file_is_a_parse_error(tmp_path):
    with pytest.raises(ParseError) as info:
        parse_bvh(tmp_path / "missing.bvh")
    assert info.value.line is None and "missing.bvh" in str(info.value)


def test_zero_channels_with_frames():
    text = "HIERARCHY\nROOT A\n{\nOFFSET 0 0 0\nCHANNELS 0\n}\nMOTION\nFrames: 1\nFrame Time: 1\n\n"
    with pytest.raises(ParseError) as info:
        parse_bvh("empty.bvh", text=text)
    assert info.value.line == 8
    ok = parse_bvh("empty.bvh", text=text.replace("Frames: 1", "Frames: 0"))
    assert ok.motion.shape == (0, 0) and bvh_positions(ok).shape == (0, 1, 3)
