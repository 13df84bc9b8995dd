"""hgp-ppl: 3D human pose estimation with the hierarchical GP-LVM.

The names below are imported on first use (PEP 562), not with the package:
``import hgp_ppl.cli`` must not pay for NumPy and JAX before it knows it needs
them (``hgp-ppl --help``).  ``from hgp_ppl import load_trial`` works as ever.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

#: Public name -> the submodule that defines it.
_EXPORTS = {
    "Bone": "acclaim",
    "Motion": "acclaim",
    "Skeleton": "acclaim",
    "parse_amc": "acclaim",
    "parse_asf": "acclaim",
    "Trial": "data",
    "load_skeleton": "data",
    "load_trial": "data",
    "parse_trial_spec": "data",
    "DataError": "errors",
    "ParseError": "errors",
    "MARKER_NAMES": "kinematics",
    "MARKERS": "kinematics",
    "joint_positions": "kinematics",
    "markers": "kinematics",
    "LEAF_BONES": "pose",
    "PoseLayout": "pose",
    "pose_layout": "pose",
    "enable_compilation_cache": "compilation_cache",
}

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
    "enable_compilation_cache",
    "joint_positions",
    "load_skeleton",
    "load_trial",
    "markers",
    "parse_amc",
    "parse_asf",
    "parse_trial_spec",
    "pose_layout",
]


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value  # later lookups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
