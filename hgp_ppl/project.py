"""``hgp-ppl project``: motion capture through a camera, as a 2D keypoint detector's file.

``hgp-ppl project --asf 35.asf --amc 35_01.amc --frames 1:40:4 --camera cam.json
--format coco17 --noise-px 2 --drop 0.1 --seed 0 --out keypoints.json``

Each AMC frame is rendered as recorded (root translation and rotation
included, like ``hgp-ppl markers``); every keypoint of the format is placed at
the skeleton joint nearest its anatomical meaning (:data:`KEYPOINT_JOINTS`,
the table in docs/keypoints.md), projected through the pinhole camera
(:mod:`hgp_ppl.camera`), given Gaussian pixel noise of ``--noise-px`` (both
coordinates, independently), and a fraction ``--drop`` of the keypoints is
dropped at random; the result is written in the chosen format with the AMC
frame numbers as frames (COCO ``image_id``).

Random numbers come from ``numpy.random.default_rng(--seed)``: first the
noise, ``normal(0, σ, (T, 17, 2))``, then the drops, ``random((T, 17)) <
P``, both drawn for every keypoint whatever its visibility, so one seed gives
the same noise with any ``--drop``.  A keypoint is also missing where the
format has no joint for it (COCO's eyes and ears), where the joint is at or
behind the camera, and where its noise-free projection falls outside the
image (a detector reports nothing there).

This module imports nothing heavy at import time (``cli.py`` imports it).
"""

from __future__ import annotations

import argparse
import functools
import math

from .cli_util import PROG, UsageError, check_cli_output, frames_arg, seed_arg

#: Per format, per keypoint (in the format's order): the skeleton point it is
#: rendered at, ``(bone, "start" | "end")`` of the CMU ASF (``("root", "end")``:
#: the root position), or None for a keypoint the skeleton has no joint for
#: (written as missing).
KEYPOINT_JOINTS: dict[str, tuple[tuple[str, str] | None, ...]] = {
    "coco17": (
        ("head", "end"),  # nose: the skull's end, the head marker (the ASF has no face points)
        None, None, None, None,  # left_eye, right_eye, left_ear, right_ear: no joint
        ("lhumerus", "start"), ("rhumerus", "start"),
        ("lradius", "start"), ("rradius", "start"),
        ("lwrist", "start"), ("rwrist", "start"),
        ("lfemur", "start"), ("rfemur", "start"),
        ("ltibia", "start"), ("rtibia", "start"),
        ("lfoot", "start"), ("rfoot", "start"),
    ),
    "h36m17": (
        ("root", "end"),  # pelvis
        ("rfemur", "start"), ("rtibia", "start"), ("rfoot", "start"),
        ("lfemur", "start"), ("ltibia", "start"), ("lfoot", "start"),
        ("upperback", "end"),  # spine: the middle of the back, halfway from the root to the neck
        ("lowerneck", "start"),  # thorax: the base of the neck, the neck marker
        ("upperneck", "end"),  # neck_nose: the top of the neck, the start of the head bone
        ("head", "end"),  # head: the top of the head, the head marker
        ("lhumerus", "start"), ("lradius", "start"), ("lwrist", "start"),
        ("rhumerus", "start"), ("rradius", "start"), ("rwrist", "start"),
    ),
}

FORMAT_CHOICES = tuple(KEYPOINT_JOINTS)


def _nonnegative(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"{text}: expected a finite number >= 0")
    return value


def _fraction(text: str) -> float:
    value = _nonnegative(text)
    if value > 1:
        raise argparse.ArgumentTypeError(f"{text}: expected a fraction between 0 and 1")
    return value


def configure_project(p: argparse.ArgumentParser) -> None:
    """Add the ``project`` subcommand's options to ``p``."""
    p.add_argument("--asf", required=True, metavar="FILE", help="the skeleton the AMC was recorded on")
    p.add_argument("--amc", required=True, metavar="FILE", help="the motion")
    p.add_argument("--frames", type=frames_arg, metavar="START:STOP[:STEP]",
                   help="AMC frame numbers START <= n < STOP, every STEP-th (default: every frame in the file)")
    p.add_argument("--camera", required=True, metavar="CAM.json",
                   help="the pinhole camera: JSON {fx, fy, cx, cy, R, t, width, height}, X_c = R X_w + t in mm "
                   "(docs/keypoints.md)")
    p.add_argument("--format", required=True, choices=FORMAT_CHOICES,
                   help="coco17: a COCO keypoint results JSON; h36m17: an .npz of keypoints (T, 17, 2), "
                   "confidence (T, 17), frames (T,)")
    p.add_argument("--noise-px", type=_nonnegative, default=0.0, metavar="SIGMA",
                   help="standard deviation of the Gaussian pixel noise on each coordinate (default 0)")
    p.add_argument("--drop", type=_fraction, default=0.0, metavar="P",
                   help="drop each keypoint with probability P, written as missing (default 0)")
    p.add_argument("--seed", type=seed_arg, default=0, help="seed of the noise and the drops (default 0)")
    p.add_argument("--out", required=True, metavar="FILE", help="the keypoint file to write")


@functools.cache
def _points_batch():
    """Skeleton points of a batch of frames, jitted on first use (importing JAX)."""
    import jax

    from . import kinematics

    return jax.jit(jax.vmap(kinematics.markers, in_axes=(None, 0, 0)))


def project_motion(skeleton, motion, cam, format: str, *, noise_px: float = 0.0, drop: float = 0.0,
                   seed: int = 0):
    """The detector-like keypoints of every frame of ``motion`` on ``skeleton``
    through ``cam``: ``(raw17 (T, 17, 2) px, NaN where missing, visible (T, 17)
    bool, counts)`` with ``counts`` a dict of why keypoints are missing
    (``no_joint``, ``behind``, ``off_image``, ``dropped``)."""
    import numpy as np

    from . import kinematics
    from .camera import depth, in_image, project
    from .pose import motion_channels, motion_root

    sources = KEYPOINT_JOINTS[format]
    points = [(str(i), *(src or ("root", "end"))) for i, src in enumerate(sources)]
    kin = kinematics.build(skeleton, markers=tuple(points))
    channels = motion_channels(skeleton, motion)
    root = motion_root(skeleton, motion)
    world = np.asarray(_points_batch()(kin, channels, root),
                       dtype=np.float64)  # (T, 17, 3) mm
    T = world.shape[0]
    has_joint = np.broadcast_to(np.asarray([s is not None for s in sources]), (T, len(sources)))
    clean = project(cam, world)
    front = depth(cam, world) > 0
    inside = in_image(cam, clean)
    rng = np.random.default_rng(seed)
    noise = rng.normal(0.0, 1.0, (T, len(sources), 2)) * noise_px
    dropped = rng.random((T, len(sources))) < drop
    visible = has_joint & front & inside & ~dropped
    raw = np.where(visible[..., None], clean + noise, np.nan)
    counts = {
        "no_joint": int((~has_joint).sum()),
        "behind": int((has_joint & ~front).sum()),
        "off_image": int((has_joint & front & ~inside).sum()),
        "dropped": int((has_joint & front & inside & dropped).sum()),
    }
    return raw, visible, counts


def run_project(args: argparse.Namespace) -> int:
    """The ``project`` subcommand: render the AMC's markers through the camera as
    keypoints (with optional pixel noise and drops) and write them in ``--format``.
    Returns the exit status; bad arguments are a ``UsageError``."""
    from .acclaim import parse_amc, parse_asf
    from .camera import load_camera
    from .keypoints import write_coco, write_h36m

    prog = f"{PROG} project"
    if args.format == "h36m17" and not str(args.out).lower().endswith(".npz"):
        raise UsageError(f"--out {args.out}: h36m17 keypoints are written as an .npz; name the file *.npz",
                         prog=prog)
    check_cli_output(args.out, "--out", args.asf, args.amc, args.camera, make_parents=True)
    cam = load_camera(args.camera)
    skeleton = parse_asf(args.asf)
    motion = parse_amc(args.amc, skeleton)
    if args.frames is not None:
        motion = motion.select(args.frames)
    if len(motion) == 0:
        raise UsageError("no frames to project (--frames selects none)", prog=prog)
    raw, visible, counts = project_motion(skeleton, motion, cam, args.format, noise_px=args.noise_px,
                                          drop=args.drop, seed=args.seed)
    frames = [int(n) for n in motion.frame_numbers]
    if args.format == "coco17":
        write_coco(args.out, frames, raw, visible)
    else:
        write_h36m(args.out, frames, raw, visible.astype(float))
    print(f"{len(frames)} frames, {int(visible.sum())} of {visible.size} {args.format} keypoints visible "
          f"({counts['dropped']} dropped, {counts['off_image']} off the image, {counts['behind']} behind the "
          f"camera, {counts['no_joint']} without a joint); written to {args.out}")
    return 0
