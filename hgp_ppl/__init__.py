"""hgp-ppl: 3D human pose estimation with the hierarchical GP-LVM."""

from .acclaim import Bone, Motion, Skeleton, parse_amc, parse_asf
from .data import Trial, load_skeleton, load_trial, parse_trial_spec
from .errors import DataError, ParseError
from .kinematics import MARKER_NAMES, MARKERS, joint_positions, markers
from .pose import LEAF_BONES, PoseLayout, pose_layout

__version__ = "0.1.0"

__all__ = [
    "LEAF_BONES",
    "MARKERS",
    "MARKER_NAMES",
    "Bone",
    "DataError",
    "Motion",
    "ParseError",
    "PoseLayout",
    "Skeleton",
    "Trial",
    "joint_positions",
    "load_skeleton",
    "load_trial",
    "markers",
    "parse_amc",
    "parse_asf",
    "parse_trial_spec",
    "pose_layout",
]
