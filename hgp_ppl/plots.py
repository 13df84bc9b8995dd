"""Figures of the reproductions (matplotlib, Agg): the paper's Fig. 2 and 3,
and latent spaces with a frame's particles."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from .files import atomic_write
from .kinematics import build, joint_positions

COLOURS = {"truth": "k", "hgplvm_apf": "tab:blue", "gpdm_apf": "tab:red", "hgplvm_apf_flat": "tab:orange"}
LABELS = {"truth": "ground truth", "hgplvm_apf": "H-GPLVM + APF", "gpdm_apf": "GPDM + APF",
          "hgplvm_apf_flat": "full back-off"}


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


def skeleton_segments(skeleton, poses, layout):
    """Joint positions (F, 1 + bones, 3) in mm of pose vectors (F, 50), zero
    root, and the (start, end) row pairs of every bone."""
    kin = build(skeleton)
    pts = jax.jit(jax.vmap(lambda p: joint_positions(kin, layout.to_channels(p))))(jnp.asarray(poses))
    bones = [(0 if p < 0 else p + 1, i + 1) for i, p in enumerate(kin.parents)]
    return np.asarray(pts), bones


def plot_errors_per_frame(path, frames, errors: dict[str, np.ndarray], *, title: str, ylabel: str):
    """Fig. 3: one error curve per method over the test frames."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 3.5))
    for name, err in errors.items():
        ax.plot(frames, err, color=COLOURS.get(name), label=f"{LABELS.get(name, name)} (mean {np.mean(err):.1f} mm)")
    ax.set_xlabel("AMC frame")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.set_ylim(bottom=0)
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)


def plot_stick_figures(path, skeleton, layout, frames, rows: dict[str, np.ndarray], *, title: str,
                       view=(10.0, -70.0)):
    """Fig. 2: for a few frames, the ground truth beside each method's pose.

    ``rows``: name -> poses (len(frames), 50), drawn as one row each.
    """
    plt = _plt()
    fig = plt.figure(figsize=(2.2 * len(frames), 2.6 * len(rows)))
    for r, (name, poses) in enumerate(rows.items()):
        pts, bones = skeleton_segments(skeleton, poses, layout)
        for c, frame in enumerate(frames):
            ax = fig.add_subplot(len(rows), len(frames), r * len(frames) + c + 1, projection="3d")
            p = pts[c]
            for a, b in bones:
                ax.plot(p[[a, b], 0], p[[a, b], 2], p[[a, b], 1], color=COLOURS.get(name, "tab:green"), lw=1.5)
            ax.set_box_aspect((1, 1, 1.8))
            lim = 500
            ax.set_xlim(-lim, lim)
            ax.set_ylim(-lim, lim)
            ax.set_zlim(-1000, 800)
            ax.view_init(*view)
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_zticks([])
            if r == 0:
                ax.set_title(f"frame {frame}", fontsize=9)
            if c == 0:
                ax.text2D(-0.1, 0.5, LABELS.get(name, name), transform=ax.transAxes, rotation=90,
                          va="center", fontsize=9)
    fig.suptitle(title)
    fig.tight_layout()
    save_figure(fig, path, dpi=100)


def plot_latent_particles(path, model, particles: dict, weights, *, title: str):
    """Every node's 2-D latent space: training latents (per activity) and one
    frame's final particles (size by weight)."""
    plt = _plt()
    tr = model.trained
    names = [n for n in model.node_names if model.latent_dim(n) == 2]
    cols = 5
    rows = -(-len(names) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3 * cols, 3 * rows), squeeze=False)
    w = np.asarray(weights) / np.sum(weights)
    for ax, name in zip(axes.ravel(), names):
        for a, act in enumerate(tr.activities):
            X = tr.root_latents[a] if name == model.root else tr.latents[name][act.rows[0]:act.rows[1]]
            ax.plot(X[:, 0], X[:, 1], "-", color=f"C{a + 2}", lw=1, alpha=0.8, label=act.name)
        P = np.asarray(particles[name])
        ax.scatter(P[:, 0], P[:, 1], s=5 + 400 * w, color="k", alpha=0.6, label="particles")
        ax.set_title(name, fontsize=9)
        ax.tick_params(labelsize=7)
    for ax in axes.ravel()[len(names):]:
        ax.axis("off")
    axes.ravel()[0].legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    save_figure(fig, path, dpi=100)


def ensure_dir(path) -> Path:
    """Create directory ``path`` (and its parents) if missing; returns it as a :class:`~pathlib.Path`."""
    p = Path(path)
    p.mkdir(parents=True, exist_ok=True)
    return p


def plot_2d_overlay(path, skeleton, layout, frames, results: dict, rows, *, title=None):
    """The 2D observation (observed points, noisy) with each method's expected
    pose projected over it, one panel per frame.  ``results``: method ->
    :class:`~hgp_ppl.estimate.Estimate`; ``rows``: which frames (indices)."""
    plt = _plt()
    fig, axes = plt.subplots(1, len(rows), figsize=(2.6 * len(rows), 4.2), squeeze=False)
    truth_drawn = False
    for name, r in results.items():
        offsets = np.zeros(len(r.weights)) if r.image_offset is None else r.image_offset
        pts, bones = skeleton_segments(skeleton, r.expected_pose[rows], layout)
        for ax, k, p in zip(axes[0], rows, pts):
            for a, b in bones:
                ax.plot(p[[a, b], 2] + offsets[k], p[[a, b], 1], color=COLOURS.get(name, "tab:green"), lw=1.4,
                        label=LABELS.get(name, name) if (a, b) == bones[0] else None)
            if not truth_drawn:
                seen = r.mask[k] > 0
                ax.scatter(r.observed_points[k, seen, 0], r.observed_points[k, seen, 1], s=28, marker="s",
                           facecolors="none", edgecolors="limegreen", label="observed (2D)")
        truth_drawn = True
    for ax, f in zip(axes[0], frames):
        ax.set_aspect("equal")
        ax.set_title(f"frame {f}", fontsize=9)
        ax.set_xlabel("z (mm)", fontsize=8)
        ax.tick_params(labelsize=7)
    axes[0][0].set_ylabel("y (mm)", fontsize=8)
    axes[0][0].legend(fontsize=7, loc="lower left")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    save_figure(fig, path, dpi=100)
