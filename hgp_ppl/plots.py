"""Figures of the reproductions (matplotlib, Agg): the paper's Fig. 2 and 3,
latent spaces with a frame's particles, the 2D overlays and the
error-against-evaluations plot of ``hgp-ppl compare``.

Every figure explains itself: each panel that shows data has axis labels with
units (marker positions and errors in mm, frames as AMC frame numbers, latent
coordinates unitless), a legend wherever it holds more than one series, and a
caption where the picture needs one.  Each ``plot_*`` function writes its
figure; the ``*_figure`` function of the same name builds it and returns the
matplotlib ``Figure`` (the caller closes it).
"""

from __future__ import annotations

import textwrap
from pathlib import Path
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np

from .files import atomic_write
from .kinematics import build, joint_positions

if TYPE_CHECKING:
    from matplotlib.figure import Figure

COLOURS = {"truth": "k", "hgplvm_apf": "tab:blue", "gpdm_apf": "tab:red", "hgplvm_apf_flat": "tab:orange"}
LABELS = {"truth": "ground truth", "hgplvm_apf": "H-GPLVM + APF", "gpdm_apf": "GPDM + APF",
          "hgplvm_apf_flat": "full back-off"}

#: Particles of a node are at one point when they are within this fraction of
#: the extent of the node's training latents (the largest range of any latent
#: coordinate) of each other: one dot at the panel's scale ...
COLLAPSE_FRACTION = 0.01
#: ... and it is collapsed when at least this share of the particles sit that
#: close to one of them (systematic resampling keeps a straggler or two).
COLLAPSE_SHARE = 0.9

#: The ``gid`` of the text note on a panel whose particles are collapsed.
COLLAPSED_NOTE_GID = "collapsed-particles"


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path, *, dpi: int = 100) -> None:
    """Write ``fig`` to ``path`` atomically (:func:`hgp_ppl.files.atomic_write`;
    the format from the suffix, PNG without one) and close it, even on failure:
    an interrupted save leaves no partial image and no temporary file."""
    plt = _plt()
    try:
        fmt = Path(path).suffix.lstrip(".").lower() or "png"
        with atomic_write(path, "wb") as fh:
            fig.savefig(fh, dpi=dpi, format=fmt)
    finally:
        plt.close(fig)


def _caption(fig, text: str, *, width: int = 150, fontsize: float = 8) -> float:
    """Write ``text`` (wrapped to ``width`` characters) centred at the bottom of
    ``fig``; returns the fraction of the figure's height it takes, for
    ``tight_layout(rect=...)``."""
    lines = textwrap.wrap(text, width, break_on_hyphens=False)
    fig.text(0.5, 0.01, "\n".join(lines), ha="center", va="bottom", fontsize=fontsize, color="0.25",
             gid="caption")
    height_in = (len(lines) * 1.3 * fontsize + 6) / 72
    return min(0.4, height_in / fig.get_figheight() + 0.01)


def skeleton_segments(skeleton, poses, layout):
    """Joint positions (F, 1 + bones, 3) in mm of pose vectors (F, 50), zero
    root, and the (start, end) row pairs of every bone."""
    kin = build(skeleton)
    pts = jax.jit(jax.vmap(lambda p: joint_positions(kin, layout.to_channels(p))))(jnp.asarray(poses))
    bones = [(0 if p < 0 else p + 1, i + 1) for i, p in enumerate(kin.parents)]
    return np.asarray(pts), bones


# ---------------------------------------------------------------- Fig. 3: errors per frame


def errors_per_frame_figure(frames, errors: dict[str, np.ndarray], *, title: str, ylabel: str) -> Figure:
    """Fig. 3: one error curve per method over the test frames (x: AMC frame
    numbers; y: ``ylabel``, which should name the error and its unit, mm)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 3.5))
    for name, err in errors.items():
        ax.plot(frames, err, color=COLOURS.get(name), label=f"{LABELS.get(name, name)} (mean {np.mean(err):.1f} mm)")
    ax.set_xlabel("AMC frame number")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.set_ylim(bottom=0)
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def plot_errors_per_frame(path, frames, errors: dict[str, np.ndarray], *, title: str, ylabel: str):
    """Write :func:`errors_per_frame_figure` to ``path``."""
    save_figure(errors_per_frame_figure(frames, errors, title=title, ylabel=ylabel), path, dpi=110)


# ---------------------------------------------------------------- Fig. 2: stick figures


def stick_figures_figure(skeleton, layout, frames, rows: dict[str, np.ndarray], *, title: str,
                         view=(10.0, -70.0)) -> Figure:
    """Fig. 2: for a few frames, the ground truth beside each method's pose.

    ``rows``: name -> poses (len(frames), 50), drawn as one row each.  Every
    panel is the pose's joints in mm with the root (pelvis) at the origin: x,
    z on the floor, y (height) up.
    """
    plt = _plt()
    fig = plt.figure(figsize=(2.2 * len(frames), 2.6 * len(rows) + 0.5))
    for r, (name, poses) in enumerate(rows.items()):
        pts, bones = skeleton_segments(skeleton, poses, layout)
        label = LABELS.get(name, name)
        for c, frame in enumerate(frames):
            ax = fig.add_subplot(len(rows), len(frames), r * len(frames) + c + 1, projection="3d")
            p = pts[c]
            for k, (a, b) in enumerate(bones):
                ax.plot(p[[a, b], 0], p[[a, b], 2], p[[a, b], 1], color=COLOURS.get(name, "tab:green"), lw=1.5,
                        label=label if k == 0 else "_bone")
            ax.set_box_aspect((1, 1, 1.8))
            lim = 500
            ax.set_xlim(-lim, lim)
            ax.set_ylim(-lim, lim)
            ax.set_zlim(-1000, 800)
            ax.view_init(*view)
            ax.set_xticks([-400, 0, 400])
            ax.set_yticks([-400, 0, 400])
            ax.set_zticks([-800, 0, 800])
            ax.tick_params(labelsize=5, pad=-3)
            ax.set_xlabel("x (mm)", fontsize=6, labelpad=-8)
            ax.set_ylabel("z (mm)", fontsize=6, labelpad=-8)
            ax.set_zlabel("height y (mm)", fontsize=6, labelpad=-8)
            if r == 0:
                ax.set_title(f"frame {frame}", fontsize=9)
            if c == 0:
                ax.text2D(-0.1, 0.5, label, transform=ax.transAxes, rotation=90, va="center", fontsize=9)
    fig.suptitle(title)
    bottom = _caption(fig, "One row per pose, one column per AMC frame. Joint positions in mm with the root "
                      "(pelvis) at the origin; height y up.", fontsize=7)
    fig.tight_layout(rect=(0, bottom, 1, 1))
    return fig


def plot_stick_figures(path, skeleton, layout, frames, rows: dict[str, np.ndarray], *, title: str,
                       view=(10.0, -70.0)):
    """Write :func:`stick_figures_figure` to ``path``."""
    save_figure(stick_figures_figure(skeleton, layout, frames, rows, title=title, view=view), path, dpi=100)


# ---------------------------------------------------------------- latent spaces and particles


def _training_latents(model, name) -> list:
    """(activity name, (n_a, q) training latents) of node ``name``, per activity."""
    tr = model.trained
    return [(act.name, np.asarray(tr.root_latents[a] if name == model.root else
                                  tr.latents[name][act.rows[0]:act.rows[1]]))
            for a, act in enumerate(tr.activities)]


def _clump(particles, training):
    """The largest clump of a node's particles (N, q): the particles within
    :data:`COLLAPSE_FRACTION` of the training latents' extent (``training``
    (n, q); 1 if they have none) of one particle, in every coordinate.
    Returns (a bool mask (N,) of its members, the radius)."""
    P = np.asarray(particles, dtype=float).reshape(len(particles), -1)
    X = np.asarray(training, dtype=float).reshape(-1, P.shape[1])
    extent = float(np.max(np.ptp(X, axis=0))) if len(X) else 0.0
    if not np.isfinite(extent) or extent <= 0:
        extent = 1.0
    radius = COLLAPSE_FRACTION * extent
    if not len(P):
        return np.zeros(0, bool), radius
    near = np.max(np.abs(P[:, None] - P[None]), axis=-1) <= radius
    return near[int(np.argmax(near.sum(1)))], radius


def collapsed_particles(particles, training) -> bool:
    """Whether a node's particles (N, q) sit on (nearly) one latent point: at
    least :data:`COLLAPSE_SHARE` of them within :data:`COLLAPSE_FRACTION` of
    the extent of the node's training latents (``training``: (n, q)) of one
    particle — one dot at the panel's scale, give or take a straggler."""
    members, _ = _clump(particles, training)
    return bool(len(members)) and members.sum() >= COLLAPSE_SHARE * len(members)


def collapsed_note(particles, training) -> str:
    """The note on a panel whose particles (N, q) are collapsed
    (:func:`collapsed_particles`): how many sit on the point, and why, by the
    APF's rules (samplers/apf.py).

    Exact copies of one value were not dispersed in the last layers.  The APF
    disperses only the nodes it is searching (the frontier); once back-off has
    descended below a node (the root after the first layer, its children
    after the second, ...), that node's latent is only resampled (copied in
    proportion to the weights) at every later layer, never perturbed, so its
    distinct values die out until the copies of one or a few survivors are
    left.  (A node the search never reaches, below where back-off stopped
    because its markers are missing, takes its conditional mean given its
    parent's latent: it is as spread as that parent, which is searched.)
    Distinct particles that nearly coincide are either a searched node whose
    weights went to one particle, its copies moved only by the last, smallest
    dispersions (Σ_r = Σ·α_1⋯α_r), or an unsearched node whose conditional
    mean barely varies over its parent's particles."""
    P = np.asarray(particles, dtype=float).reshape(len(particles), -1)
    members, radius = _clump(P, training)
    n, k = len(P), int(members.sum())
    distinct = len(np.unique(P, axis=0))
    inside = len(np.unique(P[members], axis=0))
    at = "at one latent point" if inside == 1 else f"within {radius:.2g} of one latent point"
    where = f"all {n} particles {at}" if k == n else f"{k} of {n} particles {at}"
    if distinct > 1:
        where += f" ({distinct} distinct values{'' if k == n else ' in all'})"
    if inside < k:
        survivors = "one survivor" if inside == 1 else f"{inside} survivors"
        why = ("the APF backed off below this node, after which it no longer disperses its latent, only "
               f"resamples (copies) it, so copies of {survivors} remain; the search went on in the nodes below")
    else:
        why = ("either searched to the end with the weight on one particle, its copies moved only by the "
               "last, smallest dispersions, or never searched (back-off stopped above it: its markers are "
               "missing) with a conditional mean that barely varies")
    return f"{where}: {why}"


def latent_particles_figure(model, particles: dict, weights, *, title: str) -> Figure:
    """Every node's 2-D latent space (x: latent dimension 1, y: latent dimension
    2, unitless): the training latents (one line per activity) and one frame's
    final particles (area by weight), each panel with its legend.  A panel
    whose particles sit on (nearly) one point (:func:`collapsed_particles`)
    carries a note saying why (:func:`collapsed_note`, ``gid``
    :data:`COLLAPSED_NOTE_GID`)."""
    plt = _plt()
    names = [n for n in model.node_names if model.latent_dim(n) == 2]
    skipped = [n for n in model.node_names if model.latent_dim(n) != 2]
    cols = min(5, max(1, len(names)))
    rows = max(1, -(-len(names) // cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.3 * cols, 3.4 * rows + 0.6), squeeze=False)
    w = np.asarray(weights, dtype=float)
    w = w / np.sum(w)
    for ax, name in zip(axes.ravel(), names):
        training = _training_latents(model, name)
        for a, (act, X) in enumerate(training):
            ax.plot(X[:, 0], X[:, 1], "-", color=f"C{a + 2}", lw=1, alpha=0.8, label=f"training: {act}")
        P = np.asarray(particles[name])
        ax.scatter(P[:, 0], P[:, 1], s=5 + 400 * w, color="k", alpha=0.6, label="final particles")
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("latent dimension 1", fontsize=7)
        ax.set_ylabel("latent dimension 2", fontsize=7)
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=6, loc="upper right", framealpha=0.7)
        X_all = np.concatenate([X for _, X in training])
        if collapsed_particles(P, X_all):
            c = P[_clump(P, X_all)[0]].mean(0)
            ax.scatter(c[:1], c[1:2], s=150, facecolors="none", edgecolors="tab:red", lw=1.2, label="_collapsed")
            note = "\n".join(textwrap.wrap(collapsed_note(P, X_all), 48, break_on_hyphens=False))
            ax.text(0.02, 0.02, note, transform=ax.transAxes, fontsize=5.5, va="bottom", ha="left", color="tab:red",
                    gid=COLLAPSED_NOTE_GID,
                    bbox={"facecolor": "white", "edgecolor": "tab:red", "alpha": 0.85, "pad": 2})
    for ax in axes.ravel()[len(names):]:
        ax.axis("off")
    fig.suptitle(title)
    text = ("Lines: each activity's training latents (latent coordinates are unitless). Dots: the frame's final "
            "particles, area proportional to weight. A red ring and note mark a node whose particles (nearly) all "
            "sit on one latent point, and say why.")
    if skipped:
        text += f" Not drawn (latent space not 2-D): {', '.join(skipped)}."
    bottom = _caption(fig, text, width=int(30 * cols), fontsize=8)
    fig.tight_layout(rect=(0, bottom, 1, 1))
    return fig


def plot_latent_particles(path, model, particles: dict, weights, *, title: str):
    """Write :func:`latent_particles_figure` to ``path``."""
    save_figure(latent_particles_figure(model, particles, weights, title=title), path, dpi=100)


def ensure_dir(path) -> Path:
    """Create directory ``path`` (and its parents) if missing; returns it as a :class:`~pathlib.Path`."""
    p = Path(path)
    p.mkdir(parents=True, exist_ok=True)
    return p


# ---------------------------------------------------------------- 2D observations


def overlay_2d_figure(skeleton, layout, frames, results: dict, rows, *, title=None) -> Figure:
    """The 2D observation (observed points, noisy) with each method's expected
    pose projected over it, one panel per frame.  ``results``: method ->
    :class:`~hgp_ppl.estimate.Estimate`; ``rows``: which frames (indices).  The
    image is the orthographic side view: horizontal z, vertical height y, mm;
    every panel has its labels and legend."""
    plt = _plt()
    fig, axes = plt.subplots(1, len(rows), figsize=(2.6 * len(rows), 4.6), squeeze=False)
    truth_drawn = False
    for name, r in results.items():
        offsets = np.zeros(len(r.weights)) if r.image_offset is None else r.image_offset
        pts, bones = skeleton_segments(skeleton, r.expected_pose[rows], layout)
        for ax, k, p in zip(axes[0], rows, pts):
            for a, b in bones:
                ax.plot(p[[a, b], 2] + offsets[k], p[[a, b], 1], color=COLOURS.get(name, "tab:green"), lw=1.4,
                        label=LABELS.get(name, name) if (a, b) == bones[0] else "_bone")
            if not truth_drawn:
                seen = r.mask[k] > 0
                ax.scatter(r.observed_points[k, seen, 0], r.observed_points[k, seen, 1], s=28, marker="s",
                           facecolors="none", edgecolors="limegreen", label="observed markers (2D)")
        truth_drawn = True
    for ax, f in zip(axes[0], frames):
        ax.set_aspect("equal")
        ax.set_title(f"frame {f}", fontsize=9)
        ax.set_xlabel("image horizontal z (mm)", fontsize=8)
        ax.set_ylabel("image vertical y (mm)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=6, loc="best")
    if title:
        fig.suptitle(title)
    bottom = _caption(fig, "Squares: the observed 2D markers (with noise; unobserved markers are not drawn). "
                      "Lines: each method's expected pose, projected. One panel per AMC frame; mm.",
                      width=int(45 * len(rows)), fontsize=7)
    fig.tight_layout(rect=(0, bottom, 1, 1))
    return fig


def plot_2d_overlay(path, skeleton, layout, frames, results: dict, rows, *, title=None):
    """Write :func:`overlay_2d_figure` to ``path``."""
    save_figure(overlay_2d_figure(skeleton, layout, frames, results, rows, title=title), path, dpi=100)


# ---------------------------------------------------------------- hgp-ppl compare


def error_vs_evaluations_figure(result: dict, *, error: str = "optimistic_error_mm") -> Figure:
    """Error (mean over frames; mean ± sd over seeds) against log-density
    evaluations per frame, one line per sampler / backed-off depth /
    refinement (``result``: what :func:`hgp_ppl.compare.compare` returns)."""
    from .compare import summary_rows

    plt = _plt()
    rows = summary_rows(result)
    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    lines: dict = {}
    for r in rows:
        lines.setdefault((r["sampler"], r["backed_off"], r["refine"]), []).append(r)
    for (sampler, depth, method), rs in sorted(lines.items()):
        rs = sorted(rs, key=lambda r: r["evaluations_per_frame"])
        x = [r["evaluations_per_frame"] for r in rs]
        y = np.asarray([r[error] for r in rs])
        sd = np.asarray([r[error.replace("_mm", "") + "_sd"] for r in rs])
        label = sampler + (f", backed off at depth {depth}" if depth else "") + (
            f", refine {method}" if method != "none" else "")
        ax.errorbar(x, y, yerr=sd, marker="o", capsize=3, label=label)
    ax.set_xscale("log")
    ax.set_xlabel("log-density evaluations per frame (log scale)")
    ax.set_ylabel(f"{error.replace('_error_mm', '').replace('_', ' ')} error (mm)")
    ax.set_title(f"{result.get('test') or 'test frames'}: error against evaluations (bars: sd over seeds)")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig
