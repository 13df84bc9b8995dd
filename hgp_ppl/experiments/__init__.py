"""The paper's experiments, one function (and ``hgp-ppl reproduce`` command) each.

- :func:`novel_pose` — §5.1, novel poses from 3D mocap (:mod:`.novel_pose`);
- :func:`combined_pose` — §5.2, walking whilst waving from 9 points in 2D (:mod:`.combined_pose`);
- :func:`occlusion` — §5.3, occluded right arm and lost knee in 2D (:mod:`.occlusion`);
- §6, leave-one-activity-out and a greedy choice of basis activities
  (:func:`.basis_activities.basis_activities`, its own table
  :func:`.basis_activities.format_basis_table`), imported when first run, so
  that ``python -m hgp_ppl.experiments.basis_activities`` (its docs tables)
  runs the module only once.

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


def _basis_activities(**kwargs) -> dict:
    """:func:`hgp_ppl.experiments.basis_activities.basis_activities`, imported on first call."""
    from .basis_activities import basis_activities

    return basis_activities(**kwargs)


#: ``hgp-ppl reproduce NAME``: name -> (experiment function, title).
EXPERIMENTS = {
    "novel-pose": (novel_pose, "§5.1 novel poses from 3D mocap"),
    "combined-pose": (combined_pose, "§5.2 walking whilst waving, 9 points in 2D"),
    "occlusion": (occlusion, "§5.3 occluded right arm, lost knee, in 2D"),
    "basis-activities": (_basis_activities, "§6 basis activities: leave-one-out and greedy selection"),
}

__all__ = ["EXPERIMENTS", "combined_pose", "format_table", "novel_pose", "occlusion"]
