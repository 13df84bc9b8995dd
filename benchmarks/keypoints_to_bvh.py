"""From 2D keypoints through a real camera to 3D poses: the acceptance measurement.

35_01 frames 1–357, every 4th, projected through a pinhole camera 4 m to the
side of the subject (looking along −x at the middle of the walk, fx = fy =
1000 px, 1920 × 1080) as COCO-17 keypoints with σ = 3 px of noise and 10 % of
the keypoints dropped (seed 0; :func:`hgp_ppl.project.project_motion`), read
back through :func:`hgp_ppl.keypoints.read_keypoints`; root position and
heading unknown to the estimator.  MPJPE and PA-MPJPE (mm, in the world) of
the H-GPLVM and the GPDM baseline, both trained on the §5.1 cycles
(``trained_models(NOVEL_POSE)``), APF defaults (100 particles × 10 layers),
two seeds; plus the zero-root expected-pose error of the paper and the
reprojection error (px).

    python benchmarks/keypoints_to_bvh.py [--frames 1:358:4] [--seeds 0 1] [--sigma-px 5]
        [--bvh OUT.bvh] [--json OUT.json] [--passes K] [--no-camera] [--results RESULTS.json]
    python benchmarks/keypoints_to_bvh.py --table RESULTS.json     # the Markdown table of a results file
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))


def side_camera(trial, distance_mm: float = 4000.0):
    """A camera ``distance_mm`` to the +x side of the middle of the pelvis' path, looking at it."""
    from hgp_ppl.camera import Camera
    from hgp_ppl.from_keypoints import truth_world_markers

    pelvis = truth_world_markers(trial)[:, 0]
    target = 0.5 * (pelvis.min(0) + pelvis.max(0))
    return Camera.looking_at(target + np.array([distance_mm, 0.0, 0.0]), target, fx=1000.0, width=1920, height=1080)


def synthetic_keypoints(trial, cam, *, noise_px=3.0, drop=0.1, seed=0, folder=None):
    """COCO-17 keypoints of ``trial`` through ``cam``, written and read back as a detector's file."""
    from hgp_ppl.keypoints import read_keypoints, write_coco
    from hgp_ppl.project import project_motion

    raw, visible, _ = project_motion(trial.source_skeleton, trial.motion, cam, "coco17", noise_px=noise_px,
                                     drop=drop, seed=seed)
    folder = folder or tempfile.mkdtemp(prefix="hgp-kp-")
    path = os.path.join(folder, "keypoints.json")
    write_coco(path, [int(n) for n in trial.motion.frame_numbers], raw, visible)
    return read_keypoints(path, "coco17")


def markdown_table(results: dict) -> str:
    """The Markdown table of a ``--results`` JSON: per model and seed, then mean ± sd over seeds."""
    cols = (("MPJPE (mm)", "mpjpe_mm"), ("PA-MPJPE (mm)", "pa_mpjpe_mm"), ("zero-root expected (mm)",
            "expected_error_mm"), ("reprojection (px)", "reprojection_px"), ("root error (mm)", "root_error_mm"))
    rows = results["rows"]
    lines = ["| model | seed | " + " | ".join(c for c, _ in cols) + " |", "|---|---|" + "---|" * len(cols)]

    def cell(v):
        return "–" if v is None else f"{v:.1f}"

    for r in rows:
        lines.append(f"| {r['model']} | {r['seed']} | " + " | ".join(cell(r[k]) for _, k in cols) + " |")
    for name in dict.fromkeys(r["model"] for r in rows):
        sel = [r for r in rows if r["model"] == name]
        cells = []
        for _, k in cols:
            v = [r[k] for r in sel if r[k] is not None]
            cells.append(f"**{np.mean(v):.1f} ± {np.std(v, ddof=1) if len(v) > 1 else 0.0:.1f}**" if v else "–")
        lines.append(f"| **{name}** | mean ± sd ({len(sel)} seeds) | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    if argv is None:
        argv = sys.argv[1:]
    if argv[:1] == ["--table"]:  # print a --results JSON as Markdown (docs/from-keypoints.md)
        with open(argv[1], encoding="utf-8") as fh:
            print(markdown_table(json.load(fh)))
        return 0
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", default="1:358:4")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    p.add_argument("--sigma-px", type=float, default=5.0)
    p.add_argument("--root-sd-mm", type=float, default=100.0, help="prior sd of root_x and root_z (mm)")
    p.add_argument("--particles", type=int, default=None)
    p.add_argument("--layers", type=int, default=None)
    p.add_argument("--models", nargs="+", default=["hgplvm", "gpdm"])
    p.add_argument("--passes", type=int, default=1, help="tracked passes after the first (0: frames independent)")
    p.add_argument("--no-camera", action="store_true", help="weak perspective: the camera file is not given")
    p.add_argument("--refine", default="none", help="a refinement stage after the search (H-GPLVM only)")
    p.add_argument("--bvh", default=None, help="write the H-GPLVM's first seed as BVH here")
    p.add_argument("--json", default=None, help="write the H-GPLVM's first seed's JSON here")
    p.add_argument("--results", default=None, help="write the table's rows as JSON here")
    args = p.parse_args(argv)

    from hgp_ppl.compilation_cache import enable_compilation_cache

    enable_compilation_cache()
    from hgp_ppl import load_trial
    from hgp_ppl.experiments.protocol import NOVEL_POSE, trained_models
    from hgp_ppl.files import dumps_json
    from hgp_ppl.from_keypoints import estimate_keypoints, keypoint_observation_model, prepare_keypoints

    start, stop, step = (int(x) for x in args.frames.split(":"))
    trial = load_trial("35_01", range(start, stop, step), skeleton=NOVEL_POSE.skeleton)
    cam = side_camera(trial)
    kp = synthetic_keypoints(trial, cam)
    models = trained_models(NOVEL_POSE, progress=False)
    print(f"{len(kp)} frames, {int(kp.mask.sum())} of {kp.mask.size} markers observed; camera 4 m at +x; "
          f"sigma_px {args.sigma_px}", flush=True)
    rows = []
    for name in args.models:
        model = models.hgplvm if name == "hgplvm" else models.gpdm
        camera = None if args.no_camera else cam
        size = {"width": cam.width, "height": cam.height} if args.no_camera else {}
        obs_model = keypoint_observation_model(camera, kp.format, sigma_px=args.sigma_px, root_sd_mm=args.root_sd_mm,
                                               **size)
        prepared = prepare_keypoints(model, obs_model, particles=args.particles, layers=args.layers,
                                     track={"passes": args.passes})
        for seed in args.seeds:
            t0 = time.perf_counter()
            est = estimate_keypoints(model, kp, camera, seed=seed, truth=trial, prepared=prepared,
                                     refine=args.refine if name == "hgplvm" else "none")
            wall = time.perf_counter() - t0
            mpjpe = float("nan") if est.mpjpe_mm is None else float(np.mean(est.mpjpe_mm))
            rows.append((name, seed, mpjpe, float(np.mean(est.pa_mpjpe_mm)),
                         float(np.mean(est.zero_root["expected_error_mm"])), float(np.mean(est.reprojection_px)),
                         float("nan") if args.no_camera else
                         float(np.mean(np.linalg.norm(est.root_positions_mm - est.truth_positions_mm[:, 0], axis=1))),
                         wall))
            print("  " + " ".join(f"{v:.1f}" if isinstance(v, float) else str(v) for v in rows[-1]), flush=True)
            if name == "hgplvm" and seed == args.seeds[0]:
                if args.bvh:
                    est.write_bvh(args.bvh, fps=120.0 / step)
                if args.json:
                    text = dumps_json(est.to_json(), args.json)
                    with open(args.json, "w", encoding="utf-8") as fh:
                        fh.write(text)
    if args.results:
        keys = ("model", "seed", "mpjpe_mm", "pa_mpjpe_mm", "expected_error_mm", "reprojection_px", "root_error_mm",
                "wall_seconds")
        table = {"settings": {"frames": args.frames, "passes": args.passes, "camera": not args.no_camera,
                              "refine": args.refine,
                              "root_sd_mm": args.root_sd_mm, "sigma_px": args.sigma_px},
                 "rows": [{k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in zip(keys, r)}
                          for r in rows]}
        text = dumps_json(table, args.results)
        with open(args.results, "w", encoding="utf-8") as fh:
            fh.write(text)
    print()
    print("| model | seed | MPJPE (mm) | PA-MPJPE (mm) | zero-root expected (mm) | reprojection (px) "
          "| root error (mm) | wall (s) |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r[0]} | {r[1]} | {r[2]:.1f} | {r[3]:.1f} | {r[4]:.1f} | {r[5]:.1f} | {r[6]:.1f} | {r[7]:.0f} |")
    for name in args.models:
        sel = [r for r in rows if r[0] == name]
        print(f"| {name} | mean | {np.mean([r[2] for r in sel]):.1f} | {np.mean([r[3] for r in sel]):.1f} "
              f"| {np.mean([r[4] for r in sel]):.1f} | {np.mean([r[5] for r in sel]):.1f} "
              f"| {np.mean([r[6] for r in sel]):.1f} | |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
