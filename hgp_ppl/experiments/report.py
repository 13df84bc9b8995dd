"""What an experiment reports besides its numbers: the results table, the
figures, and the §5.1 sanity references recomputed on the test frames."""

from __future__ import annotations

import numpy as np

from .protocol import REFERENCES_NOVEL_POSE
from .runner import ERRORS

METHOD_LABELS = {"hgplvm_apf": "H-GPLVM + APF", "gpdm_apf": "GPDM + APF",
                 "hgplvm_apf_flat": "H-GPLVM, full back-off"}


def machine() -> dict:
    """Where a result was measured: OS, CPU, core count, Python, JAX and its devices."""
    import os
    import platform

    import jax

    cpu = platform.processor() or None
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            cpu = next((line.split(":", 1)[1].strip() for line in fh if line.startswith("model name")), cpu)
    except OSError:
        pass
    return {"system": platform.system(), "architecture": platform.machine(), "cpu": cpu, "cpus": os.cpu_count(),
            "python": platform.python_version(), "jax": jax.__version__,
            "devices": [f"{d.platform}:{d.id}" for d in jax.devices()]}


def format_table(result: dict) -> str:
    """The results table (mean ± sd over seeds), beside the paper's numbers where it has them."""
    paper = result.get("paper", {})
    head = f"{'method':<24}" + "".join(f"{h:>20}" for h in ("optimistic (mm)", "weighted (mm)", "expected (mm)"))
    lines = [head + ("   paper opt / wtd" if paper else "")]
    for key, r in result["methods"].items():
        row = f"{METHOD_LABELS.get(key, key):<24}" + "".join(
            f"{r[e]:>13.1f} ± {r[e + '_sd']:<4.1f}" for e in ERRORS)
        if key in paper:
            row += f"   {paper[key]['optimistic_error_mm']:.1f} / {paper[key]['weighted_error_mm']:.1f}"
        lines.append(row)
    first = next(iter(result["methods"].values()))
    if "reprojection_error_mm" in first:
        lines.append("2D reprojection error over observed markers (mm):")
        for key, r in result["methods"].items():
            lines.append(f"  {METHOD_LABELS.get(key, key):<22}" + "".join(
                f"{r['reprojection_error_mm'][e]:>20.1f}" for e in ERRORS))
    if first.get("parts"):
        lines.append("3D error by body part (mm, optimistic / weighted / expected):")
        for part in first["parts"]:
            cells = []
            for key, r in result["methods"].items():
                p = r["parts"][part]
                cells.append(f"{METHOD_LABELS.get(key, key)} {p[ERRORS[0]]:.1f} / {p[ERRORS[1]]:.1f} / {p[ERRORS[2]]:.1f}")
            lines.append(f"  {part:<12} " + "   ".join(cells))
    for label, value in result.get("highlights", {}).items():
        lines.append(f"{label}: {value}")
    refs = result.get("references")
    if refs:
        lines.append(f"references: nearest training frame {refs['nearest_training_frame_mm']:.1f} mm, "
                     f"nearest frame per leaf {refs['nearest_frame_per_leaf_mm']:.1f} mm "
                     f"(stated: {refs['stated']['nearest_training_frame_mm']} / "
                     f"{refs['stated']['nearest_frame_per_leaf_mm']})")
    k = len(first.get("training_seeds", [0]))
    if k > 1:
        lines.append(f"spread over the {k} training seeds (sd of each training seed's mean over APF seeds, mm):")
        for key, r in result["methods"].items():
            lines.append(f"  {METHOD_LABELS.get(key, key):<22}" + "".join(
                f"{r[e + '_sd_training']:>20.1f}" for e in ERRORS))
    over = "seeds " + ", ".join(map(str, first["seeds"]))
    if k > 1:
        over = f"{k} training seeds × APF {over}"
    lines.append(f"mean ± sd over {over}; stage wall times:")
    for stage, sec in result["stage_seconds"].items():
        lines.append(f"  {stage:<52} {sec:8.1f} s")
    return "\n".join(lines)


def reference_errors(model, test_trial) -> dict:
    """The sanity references of the protocol, recomputed on these frames.

    - nearest training frame: the smallest marker error of any training pose;
    - nearest frame per leaf: each leaf picks the training frame whose channels,
      put into the ground-truth pose in place of its own, best fit the markers
      that leaf moves; the six picks are then assembled into one pose.
    """
    import jax.numpy as jnp

    train = np.asarray(model.trained.poses, np.float32)
    test = np.asarray(test_trial.poses, np.float32)
    markers = model.markers_batch
    tm, gt = np.asarray(markers(jnp.asarray(train))), np.asarray(markers(jnp.asarray(test)))
    whole = float(np.linalg.norm(gt[:, None] - tm[None], axis=-1).mean(-1).min(1).mean())
    assembled = test.copy()
    for leaf in model.leaves:
        ch = np.asarray(model.trained.leaf_channels[leaf])
        idx = np.asarray(model.markers_of[leaf])
        errs = []
        for j in range(train.shape[0]):
            swapped = test.copy()
            swapped[:, ch] = train[j, ch]
            m = np.asarray(markers(jnp.asarray(swapped)))
            errs.append(np.linalg.norm(m[:, idx] - gt[:, idx], axis=-1).mean(-1))
        best = np.argmin(np.stack(errs, 1), 1)
        assembled[:, ch] = train[best][:, ch]
    per_leaf = float(np.linalg.norm(np.asarray(markers(jnp.asarray(assembled))) - gt, axis=-1).mean())
    return {"nearest_training_frame_mm": whole, "nearest_frame_per_leaf_mm": per_leaf,
            "stated": REFERENCES_NOVEL_POSE}


def _picks(n: int) -> np.ndarray:
    """Five frame indices spread over ``n`` frames, ends included: the frames figures show."""
    return np.linspace(0, n - 1, 5).round().astype(int)


def novel_pose_plots(plots_dir, hg, test_trial, runs) -> list[str]:
    """§5.1's figures: optimistic error per frame (Fig. 3), ground truth beside
    each method's highest-weight particle (Fig. 2), and the H-GPLVM's latent
    spaces with one frame's final particles; the paths written."""
    from .. import plots

    out = plots.ensure_dir(plots_dir)
    frames = np.asarray(test_trial.frame_numbers)
    written = []
    p = out / "fig3_optimistic_error.png"
    plots.plot_errors_per_frame(p, frames, {m: np.mean([r.optimistic_error_mm for r in rs], 0)
                                            for m, rs in runs.items()},
                                title=f"Optimistic error per frame, {test_trial.name} (mean over seeds)",
                                ylabel="optimistic error (mm)")
    written.append(str(p))
    picks = _picks(len(frames))
    rows = {"truth": np.asarray(test_trial.poses)[picks]}
    for m, rs in runs.items():
        r = rs[0]
        best = [int(np.argmax(r.weights[i])) for i in picks]
        rows[m] = np.stack([r.poses[i, b] for i, b in zip(picks, best)])
    p = out / "fig2_stick_figures.png"
    plots.plot_stick_figures(p, hg.skeleton, hg.layout, frames[picks], rows,
                             title="Ground truth and each method's highest-weight particle (seed 0)")
    written.append(str(p))
    r = runs["hgplvm_apf"][0]
    i = int(picks[2])
    particles = {k: v[i] for k, v in r.particles.items()}
    p = out / "latent_particles.png"
    plots.plot_latent_particles(p, hg, particles, r.weights[i],
                                title=f"H-GPLVM latent spaces: training cycles and the final APF particles of frame "
                                      f"{frames[i]} (first seed)")
    written.append(str(p))
    return written


def monocular_plots(plots_dir, stem, skeleton, layout, trial, runs) -> list[str]:
    """The 2D observation with each method's projected expected pose over it,
    and the 3D expected poses from a second (frontal) viewpoint (Fig. 4(c))."""
    from .. import plots

    out = plots.ensure_dir(plots_dir)
    frames = np.asarray(trial.frame_numbers)
    picks = _picks(len(frames))
    first = {m: rs[0] for m, rs in runs.items()}
    p1 = out / f"{stem}_2d_overlay.png"
    plots.plot_2d_overlay(p1, skeleton, layout, frames[picks], first, picks,
                          title=f"{trial.name}: the 2D observation and each method's expected pose, "
                          "projected (first seed)")
    p2 = out / f"{stem}_3d_second_view.png"
    rows = {"truth": np.asarray(trial.poses)[picks]}
    rows.update({m: r.expected_pose[picks] for m, r in first.items()})
    # azim 90: looking along the walking direction z, i.e. at right angles to the camera.
    plots.plot_stick_figures(p2, skeleton, layout, frames[picks], rows, view=(10.0, 90.0),
                             title="3D expected poses seen from the front (the camera looked from the side)")
    return [str(p1), str(p2)]
