"""
Example: the latent spaces of a trained H-GPLVM
===============================================

Trains an H-GPLVM on the two §5.1 cycles of SPEC.md, 40 frames each,
``86_07:2052:2212:4`` ("swinging arms") and ``91_26:1288:1448:4`` ("walking
with hurt stomach"), one root per activity, and draws every node's 2-D latent
space laid out like Fig. 1 of the paper: the roots on the top row (one per
activity), the children of the root (lower body, abdomen, upper body) in the
middle, the five limb leaves at the bottom::

    python examples/plot_latent_spaces.py --out latent_spaces.png
    python examples/plot_latent_spaces.py --model model.npz --out latent_spaces.png

The training frames of each activity are drawn in their own colour, as a line
joining consecutive frames (a ring marks the first frame).  A root only models
its own activity's frames, so each root panel shows one trajectory.  The
background of a panel is the GP predictive variance of that node's outputs
(the mean over outputs of log10 of the variance, with the noise), light where
the node is certain and dark where it is not; each panel has its own scale
(pose channels in degrees² at the leaves, child latents above).  ``--model``
reuses a saved model (``hgp-ppl train ... --out model.npz``) instead of training.
"""

from __future__ import annotations

import argparse

import matplotlib

matplotlib.use("Agg")

import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

from hgp_ppl.model import HGPLVM
from hgp_ppl.training import FitConfig, fit, load_training_trials

#: The two §5.1 training cycles (SPEC.md).
TRAIN_SPECS = ("86_07:2052:2212:4", "91_26:1288:1448:4")
COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")


def get_model(specs=TRAIN_SPECS, *, iterations: int = FitConfig.iterations, model_path=None,
              data_dir=None) -> HGPLVM:
    """A saved model (``model_path``) or a freshly trained one, one root per spec."""
    if model_path is not None:
        return HGPLVM.load(model_path)
    trials = load_training_trials(specs, skeleton="35", data_dir=data_dir)
    trained = fit(trials, config=FitConfig(iterations=iterations))
    return HGPLVM(trained, trials[0].skeleton)


def latent_trajectories(model: HGPLVM) -> dict:
    """``{(node, activity): (frames, 2) latents}``: every non-root node per
    activity, and each root (``node == model.root``) for its own activity."""
    tr, out = model.trained, {}
    for a, act in enumerate(tr.activities):
        lo, hi = act.rows
        for node in model.node_names:
            out[node, a] = np.asarray(tr.root_latents[a] if node == model.root else tr.latents[node][lo:hi])
    return out


def log_variance_fn(model: HGPLVM, node: str, activity: int = 0):
    """``x (2,) -> mean over outputs of log10 predictive variance`` of ``node``'s GP.

    The outputs of a leaf are its pose channels, those of an inner node (or a
    root, for ``activity``) the latents of its children."""
    if model.tree.is_leaf(node):
        return lambda x: jnp.mean(jnp.log10(model.pose_conditional(node, x)[1]))
    kids = model.children(node)
    return lambda x: jnp.mean(jnp.log10(jnp.concatenate([model.conditional(c, x, activity)[1]
                                                         for c in kids])))


def panels(model: HGPLVM) -> list[list[tuple[str, int]]]:
    """Rows of (node, activity) panels, Fig. 1's layout: one root per activity on top."""
    rows = [[(model.root, a) for a in range(len(model.activities))]]
    rows += [[(n, 0) for n in level] for level in model.levels[1:]]
    return rows


def plot(model: HGPLVM, *, shade: bool = True, grid: int = 60, title: str = ""):
    layout = panels(model)
    trajs = latent_trajectories(model)
    names = model.activities
    n_cols, n_rows = max(len(r) for r in layout), len(layout)
    size = 2.9  # inches per panel
    fig = plt.figure(figsize=(n_cols * size, n_rows * size + 0.7))
    top = 0.7 / (n_rows * size + 0.7)  # room for the title and the legend
    cell_w, cell_h = 1.0 / n_cols, (1.0 - top) / n_rows
    for r, row in enumerate(layout):
        offset = (n_cols - len(row)) / 2  # rows centred, as in Fig. 1
        for i, (node, activity) in enumerate(row):
            ax = fig.add_axes([(offset + i + 0.14) * cell_w, 1 - top - (r + 1) * cell_h + 0.12 * cell_h,
                               0.78 * cell_w, 0.74 * cell_h])
            is_root = node == model.root
            acts = [activity] if is_root else range(len(names))
            pts = np.concatenate([trajs[node, a] for a in acts])
            lo, hi = pts.min(0), pts.max(0)
            pad = 0.15 * np.maximum(hi - lo, 0.2)
            lo, hi = lo - pad, hi + pad
            if shade:
                gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], grid), np.linspace(lo[1], hi[1], grid))
                xs = jnp.asarray(np.stack([gx.ravel(), gy.ravel()], 1), dtype=jnp.float32)
                lv = jax.jit(jax.vmap(log_variance_fn(model, node, activity)))(xs)
                lv = np.asarray(lv).reshape(grid, grid)
                ax.imshow(lv, origin="lower", extent=(lo[0], hi[0], lo[1], hi[1]), aspect="auto",
                          cmap="Greys", interpolation="bilinear")
            for a in acts:
                x = trajs[node, a]
                ax.plot(x[:, 0], x[:, 1], "-", color=COLOURS[a % len(COLOURS)], lw=1.2, marker=".", ms=4)
                ax.plot(x[0, 0], x[0, 1], "o", mfc="none", mec=COLOURS[a % len(COLOURS)], ms=8, mew=1.5)
            ax.set_xlim(lo[0], hi[0])
            ax.set_ylim(lo[1], hi[1])
            ax.tick_params(labelsize=6)
            label = f"root: {names[activity]}" if is_root else node.replace("_", " ")
            ax.set_title(label, fontsize=9)
    handles = [plt.Line2D([], [], color=COLOURS[a % len(COLOURS)], marker=".", label=n)
               for a, n in enumerate(names)]
    fig.legend(handles=handles, loc="upper right", ncol=len(names), fontsize=8, frameon=False)
    fig.suptitle(title, x=0.02, y=1 - 0.25 * top, ha="left", fontsize=10)
    return fig


def main(args):
    specs = tuple(args.train or TRAIN_SPECS)
    model = get_model(specs, iterations=args.iterations, model_path=args.model, data_dir=args.data_dir)
    err = np.asarray(model.reconstruction_error_mm())
    tr = model.trained
    how = (f"loaded from {args.model}" if args.model else
           f"{len(tr.objective) - 1} L-BFGS iterations, objective {tr.objective[-1]:.6g}")
    title = (f"H-GPLVM latent spaces: {', '.join(model.activities)} ({tr.poses.shape[0]} frames; {how}); "
             f"background: log10 predictive variance, light = certain")
    fig = plot(model, shade=not args.no_variance, grid=args.grid, title=title)
    fig.savefig(args.out, dpi=args.dpi)
    plt.close(fig)
    n_panels = sum(len(r) for r in panels(model))
    print(f"{args.out}: {n_panels} latent spaces ({len(model.activities)} roots) of "
          f"{tr.poses.shape[0]} training frames; {how}; "
          f"reconstruction error {err.mean():.2f} mm mean")
    return args.out


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description="Plot every latent space of a trained H-GPLVM (PNG)")
    parser.add_argument("--train", action="append", default=None, metavar="TRIAL:START:STOP:STEP",
                        help="a training activity, repeatable (default: the two §5.1 cycles "
                        f"{' and '.join(TRAIN_SPECS)})")
    parser.add_argument("--iterations", type=int, default=FitConfig.iterations,
                        help=f"L-BFGS iterations (default {FitConfig.iterations}, the library's)")
    parser.add_argument("--model", default=None, metavar="FILE",
                        help="reuse this saved model instead of training")
    parser.add_argument("--out", default="latent_spaces.png", metavar="FILE.png", help="PNG to write")
    parser.add_argument("--data-dir", default=None, help="CMU data folder (default $HGP_PPL_DATA_DIR)")
    parser.add_argument("--no-variance", action="store_true", help="no predictive-variance background")
    parser.add_argument("--grid", type=int, default=60, help="background resolution per axis (default 60)")
    parser.add_argument("--dpi", type=int, default=100)
    return parser


if __name__ == "__main__":
    main(build_parser().parse_args())
