"""From a 2D keypoint file to a BVH file: the tutorial of docs/tutorial-keypoints-to-bvh.md.

Mocap of CMU trial 35_01 is seen by a pinhole camera 4 m to the walker's side
and written as a COCO-17 keypoint file, the way a detector's output looks (3 px
of noise, 10 % of the keypoints dropped).  The §5.1 H-GPLVM then recovers the
3D motion from that file alone (root position and heading unknown), and the
result is written as JSON, as BVH (read back to check it), as an animated GIF
and as one still frame.

    python examples/keypoints_to_bvh.py [--frames 1:358:4] [--model MODEL.npz] [--out results/keypoints]
                                        [--particles 100] [--layers 10] [--data-dir DIR]

Without ``--model`` the §5.1 model is trained (or taken from the cache).
"""

from __future__ import annotations

import argparse
import json
import os

import numpy as np


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", default="1:358:4", help="AMC frames START:STOP:STEP of 35_01 (default 1:358:4)")
    p.add_argument("--model", default=None, help="a model file (default: the §5.1 H-GPLVM)")
    p.add_argument("--out", default="results/keypoints", help="folder for the outputs")
    p.add_argument("--particles", type=int, default=100)
    p.add_argument("--layers", type=int, default=10)
    p.add_argument("--still", type=int, default=None, help="index of the frame drawn as PNG (default: middle)")
    p.add_argument("--data-dir", default=None)
    return p


def side_camera(trial, distance_mm=4000.0):
    """A 1920 × 1080 camera (fx = 1000 px) ``distance_mm`` to the +x side of
    the middle of the walk, looking at it."""
    from hgp_ppl.camera import Camera
    from hgp_ppl.from_keypoints import truth_world_markers

    pelvis = truth_world_markers(trial)[:, 0]
    target = 0.5 * (pelvis.min(0) + pelvis.max(0))
    return Camera.looking_at(target + [distance_mm, 0.0, 0.0], target, fx=1000.0, width=1920, height=1080)


def main(args) -> dict:
    from hgp_ppl import load_trial
    from hgp_ppl.bvh import bvh_positions, parse_bvh
    from hgp_ppl.camera import save_camera
    from hgp_ppl.from_keypoints import estimate_keypoints
    from hgp_ppl.keypoint_animation import save_keypoint_frame
    from hgp_ppl.keypoints import read_keypoints, write_coco
    from hgp_ppl.model import HGPLVM
    from hgp_ppl.project import project_motion

    os.makedirs(args.out, exist_ok=True)
    start, stop, step = (int(x) for x in args.frames.split(":"))
    if args.model:
        model = HGPLVM.load(args.model)
    else:
        from hgp_ppl.experiments.protocol import NOVEL_POSE, trained_models

        model = trained_models(NOVEL_POSE, data_dir=args.data_dir).hgplvm
    trial = load_trial("35_01", range(start, stop, step), skeleton=model.skeleton, data_dir=args.data_dir)

    # 1. A camera and the keypoint file it would give.
    cam = side_camera(trial)
    save_camera(os.path.join(args.out, "camera.json"), cam)
    raw, visible, _ = project_motion(trial.source_skeleton, trial.motion, cam, "coco17", noise_px=3.0, drop=0.1,
                                     seed=0)
    kp_path = os.path.join(args.out, "keypoints.json")
    write_coco(kp_path, [int(n) for n in trial.frame_numbers], raw, visible)

    # 2. Read it back as any detector's file, and estimate.
    keypoints = read_keypoints(kp_path, "coco17")
    est = estimate_keypoints(model, keypoints, cam, particles=args.particles, layers=args.layers, seed=0,
                             truth=trial)
    out = est.to_json()
    print(f"{len(keypoints)} frames: MPJPE {out['mpjpe_mm']:.1f} mm, PA-MPJPE {out['pa_mpjpe_mm']:.1f} mm, "
          f"reprojection {out['reprojection_px']:.1f} px, {out['logdensity_evaluations']} evaluations")
    with open(os.path.join(args.out, "estimate.json"), "w", encoding="utf-8") as fh:
        json.dump(out, fh)

    # 3. The BVH file, read back: its joints are the JSON's markers.
    bvh_path = os.path.join(args.out, "estimate.bvh")
    est.write_bvh(bvh_path, fps=120.0 / step)
    bvh = parse_bvh(bvh_path, mm_per_unit=1.0)
    joints = bvh_positions(bvh)
    root_gap = float(np.max(np.abs(joints[:, list(bvh.joint_names).index("root")] - est.positions_mm[:, 0])))
    print(f"BVH {bvh_path}: {joints.shape[0]} frames, {len(bvh.joint_names)} joints, root within {root_gap:.3f} mm "
          f"of the JSON's pelvis")

    # 4. Pictures (the image panel framed on where the person goes, not on the whole 1920 × 1080 image).
    still = len(keypoints) // 2 if args.still is None else args.still
    png = save_keypoint_frame(os.path.join(args.out, "frame.png"), still, **est.figure_arguments())
    gif = est.animate(os.path.join(args.out, "estimate.gif"), fps=120.0 / step)
    print(f"pictures: {png}, {gif}")
    return {"estimate": out, "bvh_root_gap_mm": root_gap, "png": png, "gif": gif}


if __name__ == "__main__":
    main(build_parser().parse_args())
