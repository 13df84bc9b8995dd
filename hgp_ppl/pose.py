"""The 50-D pose vector (docs/skeletons.md) and its conversion to and from AMC frames.

The pose vector holds every AMC rotation channel except the root's six and the
finger and thumb channels, grouped by the leaf of the hierarchy that owns them,
in the order of :data:`LEAF_BONES` (bones in that order, each bone's dofs in
its ASF ``dof`` order).  Values are in the skeleton's angle unit (degrees for
CMU).  Root translation and rotation are kept beside the pose, never in it.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from .acclaim import Motion, Skeleton
from .errors import DataError
from .kinematics import MARKERS

#: Leaves of the default CMU hierarchy and the bones whose channels they own.
LEAF_BONES: dict[str, tuple[str, ...]] = {
    "left_leg": ("lfemur", "ltibia", "lfoot", "ltoes"),
    "right_leg": ("rfemur", "rtibia", "rfoot", "rtoes"),
    "abdomen": ("lowerback", "upperback", "thorax"),
    "head": ("lowerneck", "upperneck", "head"),
    "left_arm": ("lclavicle", "lhumerus", "lradius", "lwrist", "lhand"),
    "right_arm": ("rclavicle", "rhumerus", "rradius", "rwrist", "rhand"),
}


@dataclass(frozen=True)
class PoseLayout:
    """Where each channel sits in the pose vector, and which leaf owns it."""

    channel_names: tuple[str, ...]  # "bone.dof", pose-vector order
    leaves: dict[str, tuple[int, ...]]  # leaf -> pose-vector indices
    kinematic_index: tuple[int, ...]  # pose index -> Kinematics channel index
    num_kinematic_channels: int

    @property
    def dim(self) -> int:
        """The pose vector's length (50 for the CMU skeleton)."""
        return len(self.channel_names)

    def to_channels(self, pose):
        """Pose vector(s) (..., 50) -> Kinematics channel vector(s), zero elsewhere
        (fingers and thumbs).  Works on NumPy and JAX arrays, under jit."""
        pose = jnp.asarray(pose)
        out = jnp.zeros(pose.shape[:-1] + (self.num_kinematic_channels,), pose.dtype)
        return out.at[..., np.asarray(self.kinematic_index)].set(pose)


def pose_layout(skeleton: Skeleton, leaf_bones: dict[str, tuple[str, ...]] = LEAF_BONES) -> PoseLayout:
    """The pose layout of ``skeleton`` (50-D for every CMU skeleton)."""
    kin_channels = [f"{b.name}.{d}" for b in skeleton.bones for d in b.dofs]
    names, leaves = [], {}
    for leaf, bones in leaf_bones.items():
        start = len(names)
        for bone in bones:
            if not skeleton.has_bone(bone):
                raise DataError(f"{skeleton.path}: the pose layout needs bone {bone!r}, which it lacks")
            names.extend(f"{bone}.{d}" for d in skeleton.bone(bone).dofs)
        leaves[leaf] = tuple(range(start, len(names)))
    return PoseLayout(
        channel_names=tuple(names),
        leaves=leaves,
        kinematic_index=tuple(kin_channels.index(n) for n in names),
        num_kinematic_channels=len(kin_channels),
    )


def motion_channels(skeleton: Skeleton, motion: Motion) -> np.ndarray:
    """Kinematics channel vectors (frames, C) of ``skeleton`` from ``motion``,
    matched bone by bone by name, so the motion of one subject renders on
    another subject's skeleton."""
    cols = []
    for b in skeleton.bones:
        if not b.dofs:
            continue
        if b.name not in motion.channels:
            raise DataError(f"{motion.path}: no values for bone {b.name!r} of {skeleton.path}")
        values = motion.channels[b.name]
        if values.shape[1] != len(b.dofs):
            raise DataError(
                f"{motion.path}: bone {b.name!r} has {values.shape[1]} values, "
                f"{skeleton.path} expects {len(b.dofs)}"
            )
        cols.append(values)
    return np.concatenate(cols, axis=1) if cols else np.zeros((len(motion), 0))


def motion_root(skeleton: Skeleton, motion: Motion) -> np.ndarray:
    """Root values (frames, len(root_order)) of ``motion``."""
    root = motion.channels["root"]
    if root.shape[1] != len(skeleton.root_order):
        raise DataError(f"{motion.path}: root has {root.shape[1]} values, {skeleton.path} expects "
                        f"{len(skeleton.root_order)}")
    return root


def poses_from_motion(skeleton: Skeleton, motion: Motion, layout: PoseLayout | None = None) -> np.ndarray:
    """Pose vectors (frames, 50) of ``motion`` on ``skeleton``."""
    layout = layout or pose_layout(skeleton)
    return motion_channels(skeleton, motion)[:, np.asarray(layout.kinematic_index)]


def markers_moved_by(leaf_bones: dict[str, tuple[str, ...]], skeleton: Skeleton) -> dict[str, tuple[str, ...]]:
    """For each leaf (``{leaf: bones}``), the markers whose position depends on
    the rotation of one of its bones."""
    out = {}
    for leaf, bones in leaf_bones.items():
        moved = []
        for name, bone, end in MARKERS:
            # A marker at a bone's start moves with that bone's ancestors; at its
            # end, with the bone itself too.
            chain = {bone} if (end == "end" and bone != "root") else set()
            b = bone
            while b != "root":
                b = skeleton.bone(b).parent
                if b != "root":
                    chain.add(b)
            if set(bones) & chain:
                moved.append(name)
        out[leaf] = tuple(moved)
    return out
