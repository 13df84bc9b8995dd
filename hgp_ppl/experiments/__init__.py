"""The paper's experiments, one function (and ``hgp-ppl reproduce`` command) each.

- :func:`novel_pose` — §5.1, novel poses from 3D mocap (:mod:`.novel_pose`);
- :func:`combined_pose` — §5.2, walking whilst waving from 9 points in 2D (:mod:`.combined_pose`);
- :func:`occlusion` — §5.3, occluded right arm and lost knee in 2D (:mod:`.occlusion`).

Each trains (or takes from the cache) its models with
:func:`.protocol.trained_models`, runs its methods over seeds with
:mod:`.runner` and returns a JSON-ready dict; :func:`format_table` prints it.
:data:`EXPERIMENTS` maps the command-line names to ``(function, title)``.
"""

from __future__ import annotations

from .combined_pose import combined_pose
from .novel_pose import novel_pose
from .occlusion import occlusion
from .report import format_table

#: ``hgp-ppl reproduce NAME``: name -> (experiment function, title).
EXPERIMENTS = {
    "novel-pose": (novel_pose, "§5.1 novel poses from 3D mocap"),
    "combined-pose": (combined_pose, "§5.2 walking whilst waving, 9 points in 2D"),
    "occlusion": (occlusion, "§5.3 occluded right arm, lost knee, in 2D"),
}

__all__ = ["EXPERIMENTS", "combined_pose", "format_table", "novel_pose", "occlusion"]
