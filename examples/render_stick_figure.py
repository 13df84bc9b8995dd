"""
Example: a CMU frame as a 3D stick figure
=========================================

Loads one frame of a CMU trial (by its AMC frame number), renders it with the
library's forward kinematics on a chosen skeleton (by default the trial's own;
``--skeleton 35`` puts any subject's angles on subject 35's bones, as SPEC.md
asks), and draws every bone plus the 15 SPEC markers to a PNG::

    python examples/render_stick_figure.py --trial 35_01 --frame 1 --out walk.png
    python examples/render_stick_figure.py --trial 86_07 --frame 2052 --skeleton 35 --out arms.png

The root translation and rotation are applied as recorded (``--zero-root`` to
drop them), so the feet stand on the floor y = 0.  Axes are in millimetres,
with the mocap y axis drawn upwards.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import jax
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.ticker import MaxNLocator

from hgp_ppl import load_trial
from hgp_ppl.kinematics import MARKER_NAMES, build, joint_positions, marker_rows


def get_data(trial: str, frame: int, *, skeleton=None, data_dir=None):
    """The one-frame :class:`~hgp_ppl.data.Trial`."""
    return load_trial(trial, [frame], skeleton=skeleton, data_dir=data_dir)


def render(trial, *, zero_root: bool = False):
    """Joint positions (1 + bones, 3) in mm, each bone's (start, end) row pair,
    and the 15 markers (15, 3) of the trial's first frame."""
    kin = build(trial.skeleton)  # every bone, not only those the markers need
    root = None if zero_root else trial.root[0]
    points = np.asarray(jax.jit(joint_positions)(kin, trial.channels[0], root))
    bones = [(0 if p < 0 else p + 1, i + 1) for i, p in enumerate(kin.parents)]
    return points, bones, points[np.asarray(marker_rows(kin))]


def _mm_to_plot(p):
    """Mocap (x, y, z) with y up -> matplotlib 3D (x, z, y), whose third axis is up."""
    p = np.asarray(p)
    return p[..., 0], p[..., 2], p[..., 1]


def plot(points, bones, markers_mm, *, title: str, elev: float = 12.0, azim: float = -60.0):
    fig = plt.figure(figsize=(6, 6))
    ax = fig.add_subplot(projection="3d")
    for a, b in bones:
        ax.plot(*_mm_to_plot(points[[a, b]]), color="0.3", lw=2)
    ax.scatter(*_mm_to_plot(markers_mm), color="tab:red", s=25, depthshade=False, label="15 markers")
    for name, m in zip(MARKER_NAMES, markers_mm):
        if name in ("head", "pelvis", "lfoot", "rfoot", "lwrist", "rwrist"):
            ax.text(*_mm_to_plot(m), f" {name}", fontsize=7, color="tab:red")
    # Equal aspect: one cube around the figure, reaching down to the floor.
    lo, hi = points.min(axis=0), points.max(axis=0)
    lo[1] = min(lo[1], 0.0)
    centre, half = (lo + hi) / 2, (hi - lo).max() / 2 * 1.05
    x, y, z = ([c - half, c + half] for c in centre)
    ax.set_xlim(x)
    ax.set_ylim(z)
    ax.set_zlim(y)
    ax.set_box_aspect((1, 1, 1))
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        axis.set_major_locator(MaxNLocator(5))
    fx, fz = np.meshgrid(np.linspace(*x, 2), np.linspace(*z, 2))
    ax.plot_surface(fx, fz, np.zeros_like(fx), color="tab:blue", alpha=0.08)  # floor y = 0
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("z (mm)")
    ax.set_zlabel("y (mm, up)")
    ax.view_init(elev=elev, azim=azim)
    ax.set_title(title, fontsize=10)
    ax.legend(loc="upper left", fontsize=8)
    return fig


def main(args):
    trial = get_data(args.trial, args.frame, skeleton=args.skeleton, data_dir=args.data_dir)
    points, bones, markers_mm = render(trial, zero_root=args.zero_root)
    on = Path(trial.skeleton.path).name
    fig = plot(points, bones, markers_mm, title=f"{trial.name} frame {args.frame} on {on}",
               elev=args.elev, azim=args.azim)
    fig.savefig(args.out, dpi=args.dpi)
    plt.close(fig)
    names = list(MARKER_NAMES)
    feet = markers_mm[[names.index("lfoot"), names.index("rfoot")], 1]
    print(f"{args.out}: {len(bones)} bones; head y = {markers_mm[names.index('head'), 1]:.0f} mm, "
          f"pelvis y = {markers_mm[0, 1]:.0f} mm, ankles y = {feet[0]:.0f}/{feet[1]:.0f} mm, "
          f"lowest joint y = {points[:, 1].min():.0f} mm")
    return args.out


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description="Render a CMU frame as a 3D stick figure (PNG)")
    parser.add_argument("--trial", default="35_01", help="trial id, e.g. 35_01 or 91_straight_walk")
    parser.add_argument("--frame", type=int, default=1, help="AMC frame number")
    parser.add_argument("--skeleton", default=None, help="subject id or .asf path (default: the trial's own)")
    parser.add_argument("--out", default="stick_figure.png", help="PNG to write")
    parser.add_argument("--data-dir", default=None, help="CMU data folder (default $HGP_PPL_DATA_DIR)")
    parser.add_argument("--zero-root", action="store_true", help="drop the root translation and rotation")
    parser.add_argument("--elev", type=float, default=12.0, help="view elevation, degrees")
    parser.add_argument("--azim", type=float, default=-60.0, help="view azimuth, degrees")
    parser.add_argument("--dpi", type=int, default=100)
    return parser


if __name__ == "__main__":
    main(build_parser().parse_args())
