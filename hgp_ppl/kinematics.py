"""Forward kinematics in JAX, in the Acclaim convention (docs/skeletons.md).

For bone b with parent p, axis rotation C_b (ASF ``axis``, applied in its
order) and motion rotation M_b (AMC values, applied in the ``dof`` order)::

    R_b = R_p · C_b · M_b · C_bᵀ,     end_b = start_b + R_b · direction_b · length_b

A bone starts where its parent ends; the root's start and end are its position.

:func:`build` turns a :class:`~hgp_ppl.acclaim.Skeleton` into a
:class:`Kinematics` PyTree (arrays plus static topology), and
:func:`joint_positions` / :func:`markers` are pure functions of that PyTree and
a pose, safe under ``jit`` and ``vmap``.  Everything is in millimetres.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from .acclaim import Skeleton
from .arrays import to_device

AXES = "xyz"

#: The 15 markers (docs/skeletons.md), in order, as (name, bone, "start" | "end").
MARKERS: tuple[tuple[str, str, str], ...] = (
    ("pelvis", "root", "end"),
    ("lhip", "lfemur", "start"),
    ("rhip", "rfemur", "start"),
    ("lknee", "ltibia", "start"),
    ("rknee", "rtibia", "start"),
    ("lfoot", "lfoot", "start"),
    ("rfoot", "rfoot", "start"),
    ("neck", "lowerneck", "start"),
    ("head", "head", "end"),
    ("lshoulder", "lhumerus", "start"),
    ("rshoulder", "rhumerus", "start"),
    ("lelbow", "lradius", "start"),
    ("relbow", "rradius", "start"),
    ("lwrist", "lwrist", "start"),
    ("rwrist", "rwrist", "start"),
)
MARKER_NAMES: tuple[str, ...] = tuple(m[0] for m in MARKERS)


def rotation_matrix(angles_rad, order: str) -> np.ndarray:
    """NumPy rotation for Euler ``angles_rad`` (x, y, z) applied in ``order``
    (e.g. "XYZ": about x first, so R = Rz·Ry·Rx)."""
    R = np.eye(3)
    for axis in order.lower():
        k = AXES.index(axis)
        E, K = _axis_generators(np.asarray(k))
        a = float(angles_rad[k])
        R = (E + np.cos(a) * (np.eye(3) - E) + np.sin(a) * K) @ R
    return R


def _axis_generators(axis_ids: np.ndarray):
    """For elementary rotations about axes ``axis_ids`` (any shape): the
    projector e·eᵀ and the cross-product matrix [e]×, so that
    R(θ) = E + cos θ (I − E) + sin θ K."""
    e = np.eye(3)[axis_ids]  # (..., 3)
    E = e[..., :, None] * e[..., None, :]
    K = np.zeros(axis_ids.shape + (3, 3))
    x, y, z = e[..., 0], e[..., 1], e[..., 2]
    K[..., 0, 1], K[..., 0, 2] = -z, y
    K[..., 1, 0], K[..., 1, 2] = z, -x
    K[..., 2, 0], K[..., 2, 1] = -y, x
    return E, K


@dataclass(frozen=True)
class Kinematics:
    """Arrays for forward kinematics on one skeleton (a PyTree).

    ``channel_names`` fixes the layout of the *channel vector*: every non-root
    AMC value of the skeleton, bone by bone in skeleton order, dof by dof.
    """

    axis_rot: jax.Array  # (B, 3, 3) C_b
    offset_mm: jax.Array  # (B, 3) direction_b · length_b in mm
    slot_E: jax.Array  # (B, 3, 3, 3) generators of the three motion slots, conjugated by C_b
    slot_K: jax.Array
    root_axis_rot: jax.Array  # (3, 3)
    root_slot_E: jax.Array  # (3, 3, 3)
    root_slot_K: jax.Array
    root_offset_mm: jax.Array  # (3,) ASF root position
    mm_per_unit: float = 1.0
    radians_per_unit: float = 1.0
    bone_names: tuple[str, ...] = ()
    parents: tuple[int, ...] = ()  # index into bones, -1 for the root
    slot_channels: tuple[tuple[int, ...], ...] = ()  # per bone 3 slots: channel index or -1
    root_translation: tuple[int, ...] = ()  # root-vector index of tx, ty, tz (or -1)
    root_slots: tuple[int, ...] = ()  # root-vector index per rotation slot or -1
    channel_names: tuple[str, ...] = ()  # "bone.rx" ...
    marker_rows: tuple[int, ...] = ()  # rows of joint_positions holding the 15 markers (build_markers), or ()

    @property
    def num_channels(self) -> int:
        """The length of the channel vector."""
        return len(self.channel_names)

    def index(self, bone: str) -> int:
        """The index of ``bone`` in ``bone_names``; a :class:`ValueError` if there is none."""
        return self.bone_names.index(bone)

    def point_index(self, bone: str, end: str) -> int:
        """Row of :func:`joint_positions` holding ``bone``'s start or end."""
        if bone == "root":
            return 0
        i = self.index(bone)
        return (self.parents[i] + 1) if end == "start" else i + 1


jax.tree_util.register_dataclass(
    Kinematics,
    data_fields=[
        "axis_rot", "offset_mm", "slot_E", "slot_K",
        "root_axis_rot", "root_slot_E", "root_slot_K", "root_offset_mm",
    ],
    meta_fields=[
        "mm_per_unit", "radians_per_unit", "bone_names", "parents",
        "slot_channels", "root_translation", "root_slots", "channel_names", "marker_rows",
    ],
)


def build(skeleton: Skeleton, bones: tuple[str, ...] | None = None, *, markers=None) -> Kinematics:
    """Kinematics for ``skeleton``; with ``bones``, only those bones and their
    ancestors are computed (the channel layout stays the whole skeleton's).
    With ``markers`` ((name, bone, "start" | "end") triples), only the bones
    those points need, and :attr:`Kinematics.marker_rows` says where they are."""
    if markers is not None:
        # A bone's start is its parent's end: a "start" marker needs the parent only.
        bones = tuple(b if e == "end" else skeleton.bone(b).parent for _, b, e in markers)
        bones = tuple(b for b in bones if b != "root")
    deg = np.pi / 180.0 if skeleton.angle_unit == "deg" else 1.0
    channel_names, channel_of = [], {}
    for b in skeleton.bones:
        for d in b.dofs:
            channel_of[(b.name, d)] = len(channel_names)
            channel_names.append(f"{b.name}.{d}")
    keep = list(skeleton.bone_names)
    if bones is not None:
        needed = set()
        for name in bones:
            while name != "root":
                needed.add(name)
                name = skeleton.bone(name).parent
        keep = [n for n in skeleton.bone_names if n in needed]
    index = {n: i for i, n in enumerate(keep)}
    parents, slots, axis_ids, rots, offsets = [], [], [], [], []
    for n in keep:
        b = skeleton.bone(n)
        parents.append(-1 if b.parent == "root" else index[b.parent])
        # Slots in application order; absent slots get angle 0 (identity).
        slot = [channel_of[(n, d)] for d in b.dofs] + [-1] * (3 - len(b.dofs))
        ax = [AXES.index(d[1]) for d in b.dofs] + [0] * (3 - len(b.dofs))
        slots.append(tuple(slot))
        axis_ids.append(ax)
        rots.append(rotation_matrix(np.asarray(b.axis) * deg, b.axis_order))
        offsets.append(np.asarray(b.direction) * b.length * skeleton.mm_per_unit)
    E, K = _axis_generators(np.asarray(axis_ids, dtype=int).reshape(len(keep), 3))
    order = skeleton.root_order
    trans = tuple(order.index(t) if t in order else -1 for t in ("tx", "ty", "tz"))
    root_rot = [c for c in order if c.startswith("r")]
    root_slots = tuple(order.index(c) for c in root_rot) + (-1,) * (3 - len(root_rot))
    rE, rK = _axis_generators(np.asarray([AXES.index(c[1]) for c in root_rot] + [0] * (3 - len(root_rot))))
    f = to_device
    rots_np = np.asarray(rots).reshape(len(keep), 3, 3)
    rows = ()
    if markers is not None:
        def row(bone, end):
            if end == "start":
                bone = skeleton.bone(bone).parent
            return 0 if bone == "root" else index[bone] + 1
        rows = tuple(row(b, e) for _, b, e in markers)
    return Kinematics(
        axis_rot=f(rots_np),
        offset_mm=f(np.asarray(offsets).reshape(len(keep), 3)),
        # C·R(θ)·Cᵀ = C E Cᵀ + cos θ (I − C E Cᵀ) + sin θ C K Cᵀ: conjugating the
        # generators once here saves two matrix products per bone and pose.
        slot_E=f(np.einsum("bij,bsjk,blk->bsil", rots_np, E, rots_np)),
        slot_K=f(np.einsum("bij,bsjk,blk->bsil", rots_np, K, rots_np)),
        root_axis_rot=f(rotation_matrix(np.asarray(skeleton.root_orientation) * deg, skeleton.root_axis_order)),
        root_slot_E=f(rE),
        root_slot_K=f(rK),
        root_offset_mm=f(np.asarray(skeleton.root_position) * skeleton.mm_per_unit),
        mm_per_unit=float(skeleton.mm_per_unit),
        radians_per_unit=float(deg),
        bone_names=tuple(keep),
        parents=tuple(parents),
        slot_channels=tuple(slots),
        root_translation=trans,
        root_slots=root_slots,
        channel_names=tuple(channel_names),
        marker_rows=rows,
    )


def _gather(values, indices):
    """values[indices] with -1 meaning 0 (static indices)."""
    idx = np.asarray(indices)
    safe = np.where(idx < 0, 0, idx)
    return jnp.where(jnp.asarray(idx >= 0), values[..., safe], 0.0)


# π/2 in three parts, the first two with few enough significant bits that j · part
# is exact in float32 for the quadrant counts j of joint angles (Cody & Waite).
_HALF_PI = (1.5703125, 4.837512969970703e-4, 7.549790126404332e-8)


def sincos(theta):
    """(sin θ, cos θ), elementwise.

    In float32: one range reduction to [−π/4, π/4] and the minimax polynomials
    of Cephes' ``sinf`` and ``cosf``, within 1e-7 of the exact values for
    |θ| ≤ 50 rad (tests/test_kinematics.py) and about 3× faster than XLA's
    ``sin`` and ``cos`` on CPU, which took half the time of forward kinematics.
    Other dtypes (float64) use ``jnp.sin`` and ``jnp.cos``."""
    theta = jnp.asarray(theta)
    if theta.dtype != jnp.float32:
        return jnp.sin(theta), jnp.cos(theta)
    j = jnp.round(theta * np.float32(2 / np.pi))
    r = ((theta - j * _HALF_PI[0]) - j * _HALF_PI[1]) - j * _HALF_PI[2]
    z = r * r
    s = r + r * z * (-1.6666654611e-1 + z * (8.3321608736e-3 + z * -1.9515295891e-4))
    c = 1.0 - 0.5 * z + z * z * (4.166664568298827e-2 + z * (-1.388731625493765e-3 + z * 2.443315711809948e-5))
    q = j.astype(jnp.int32) & 3  # the quadrant: (sin, cos) = (s, c), (c, −s), (−s, −c), (−c, s)
    odd = (q & 1) == 1
    sin, cos = jnp.where(odd, c, s), jnp.where(odd, s, c)
    return jnp.where(q >= 2, -sin, sin), jnp.where((q == 1) | (q == 2), -cos, cos)


def _elementary(E, K, theta):
    s, c = sincos(theta)
    c, s = c[..., None, None], s[..., None, None]
    return E + c * (jnp.eye(3) - E) + s * K


def joint_positions(kin: Kinematics, channels, root=None):
    """Joint positions (mm) for one pose: row 0 is the root, row 1 + i the end
    of bone ``kin.bone_names[i]``.

    ``channels``: the channel vector (``kin.channel_names``), in the skeleton's
    angle unit.  ``root``: the AMC root values in the ASF root order (skeleton
    units and angle unit), or None for zero translation and rotation.
    """
    channels = jnp.asarray(channels)
    local = _local_rotations(kin, channels)
    if root is None:
        R_root = kin.root_axis_rot @ kin.root_axis_rot.T
        origin = kin.root_offset_mm
    else:
        root = jnp.asarray(root)
        rt = _gather(root, kin.root_slots) * kin.radians_per_unit
        rR = _elementary(kin.root_slot_E, kin.root_slot_K, rt)
        Cr = kin.root_axis_rot
        R_root = Cr @ (rR[2] @ rR[1] @ rR[0]) @ Cr.T
        origin = kin.root_offset_mm + _gather(root, kin.root_translation) * kin.mm_per_unit
    rotations, ends = [], []
    for i, p in enumerate(kin.parents):
        Rp, start = (R_root, origin) if p < 0 else (rotations[p], ends[p])
        R = Rp if local[i] is None else Rp @ local[i]  # None: a bone without motion channels
        rotations.append(R)
        ends.append(start + R @ kin.offset_mm[i])
    return jnp.stack([jnp.broadcast_to(origin, ends[0].shape if ends else origin.shape)] + ends)


def _local_rotations(kin: Kinematics, channels) -> list:
    """Per bone ``C_b M_b C_bᵀ`` (3, 3), or None for a bone without motion channels.

    Slots are filled in order (absent ones last), so the bones are grouped by
    how many they have and each group's product is one batched op: no
    identity factors are multiplied, no channel is gathered twice."""
    counts = [sum(c >= 0 for c in slots) for slots in kin.slot_channels]
    local: list = [None] * len(counts)
    eye = jnp.eye(3, dtype=kin.slot_E.dtype)
    # sin and cos of every channel used, once, then gathered per slot: computed
    # where they are broadcast over each (3, 3) matrix, XLA evaluated them
    # once per matrix entry, nine times over (half of forward kinematics).
    used = sorted({c for slots in kin.slot_channels for c in slots if c >= 0})
    at = {c: i for i, c in enumerate(used)}
    sin_all, cos_all = sincos(channels[..., np.asarray(used, dtype=int)] * kin.radians_per_unit)
    for n in (1, 2, 3):
        bones = np.asarray([b for b, c in enumerate(counts) if c == n])
        if not len(bones):
            continue
        R = None
        for k in range(n):
            chan = np.asarray([at[kin.slot_channels[b][k]] for b in bones])
            cos, sin = cos_all[..., chan, None, None], sin_all[..., chan, None, None]  # (g, 1, 1)
            E, K = kin.slot_E[bones, k], kin.slot_K[bones, k]
            S = E + cos * (eye - E) + sin * K  # (g, 3, 3)
            R = S if R is None else S @ R  # M = S_{n-1} ··· S_0: slot 0 applied first
        for i, b in enumerate(bones):
            local[b] = R[..., i, :, :]
    return local


def marker_rows(kin: Kinematics, markers=MARKERS) -> tuple[int, ...]:
    """For each marker of ``markers``, the row of :func:`joint_positions` that holds it."""
    return tuple(kin.point_index(bone, end) for _, bone, end in markers)


def markers(kin: Kinematics, channels, root=None):
    """The 15 markers (15, 3) in mm for one pose (see :func:`joint_positions`)."""
    rows = np.asarray(kin.marker_rows or marker_rows(kin))
    return joint_positions(kin, channels, root)[rows]


def build_markers(skeleton: Skeleton) -> Kinematics:
    """Kinematics pruned to the bones the 15 markers need (faster)."""
    return build(skeleton, markers=MARKERS)
