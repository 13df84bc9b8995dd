"""The ``hgp-ppl`` command line.

Each subcommand is two functions, ``configure_NAME(parser)`` (its arguments)
and ``run_NAME(args) -> int`` (the work), and one row of :data:`COMMANDS`.  To
add a subcommand, write those two functions (here or in their own module) and
add the row; shared options and error handling live in :mod:`hgp_ppl.cli_util`.

``hgp-ppl markers --asf 35.asf --amc 35_01.amc --frames 1:20:4``
    The 15 markers (mm) of each frame, as recorded (root translation and
    rotation included), as JSON or CSV.

Bad input exits with status 2 and one line on stderr; see :mod:`hgp_ppl.cli_util`.

Startup is kept short: this module imports no NumPy, JAX, SciPy or Matplotlib
(``hgp-ppl --help`` and argument errors answer in a tenth of a second instead of
two); each ``run_NAME`` imports what it needs.  JAX's persistent compilation
cache is on unless ``--compilation-cache off`` (:mod:`hgp_ppl.compilation_cache`).
"""

from __future__ import annotations

import argparse
import functools
import os
import re
import sys
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, NamedTuple

from . import __version__
from .cli_util import (
    PROG,
    ArgumentParser,
    UsageError,
    add_compilation_cache,
    add_data_dir,
    check_cli_output,
    frames_arg,
    is_stdout,
    load_trial_spec,
    output_stream,
    report,
    resolve_skeleton,
    run_guarded,
    seed_arg,
    training_spec_arg,
    trial_spec_arg,
    use_compilation_cache,
)
from .compilation_cache import prefer_fast_compilation
from .files import check_output_dir, dumps_json
from .project import configure_project, run_project

if TYPE_CHECKING:
    import numpy as np

    from .acclaim import Motion, Skeleton

#: ``hgp-ppl train --iterations`` default: ``FitConfig.iterations``, written out
#: so that ``--help`` needs no JAX (a test checks the two agree).
DEFAULT_ITERATIONS = 300

#: The 15 markers (hgp_ppl.kinematics.MARKER_NAMES, which imports JAX: written out here so that
#: --help answers at once; a test checks the two agree).
MARKERS = ("pelvis", "lhip", "rhip", "lknee", "rknee", "lfoot", "rfoot", "neck", "head", "lshoulder", "rshoulder",
           "lelbow", "relbow", "lwrist", "rwrist")
MISSING_HELP = ("markers to leave out of every frame's observation, comma-separated, from: " + ", ".join(MARKERS)
                + " (default: none)")

#: ``hgp-ppl reproduce`` choices: the keys of :data:`hgp_ppl.experiments.EXPERIMENTS`,
#: written out so that ``--help`` imports no experiment (a test checks the two agree).
REPRODUCE_EXPERIMENTS = ("novel-pose", "combined-pose", "occlusion", "basis-activities")

#: ``--refine`` choices: :data:`hgp_ppl.refine.METHODS`, written out for the same reason.
REFINE_METHODS = ("none", "latent", "pose", "pose-apf")


class Command(NamedTuple):
    help: str
    configure: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int | None]


# ---------------------------------------------------------------- markers

@functools.cache
def _markers_batch():
    """Markers of a batch of frames: (kin, channels (F, C), root (F, R)) -> (F, 15, 3) mm
    (jitted on first use: building it imports JAX)."""
    import jax

    from . import kinematics

    return jax.jit(jax.vmap(kinematics.markers, in_axes=(None, 0, 0)))


def render_markers(skeleton: Skeleton, motion: Motion) -> np.ndarray:
    """The 15 markers (frames, 15, 3) in mm of every frame of ``motion`` on
    ``skeleton``, root translation and rotation included."""
    import numpy as np

    from . import kinematics
    from .pose import motion_channels, motion_root

    kin = kinematics.build_markers(skeleton)
    channels = motion_channels(skeleton, motion)
    root = motion_root(skeleton, motion)
    return np.asarray(_markers_batch()(kin, channels, root), dtype=np.float64)


def configure_markers(p: argparse.ArgumentParser) -> None:
    p.add_argument("--asf", required=True, metavar="FILE", help="the skeleton the AMC was recorded on")
    p.add_argument("--amc", required=True, metavar="FILE", help="the motion")
    p.add_argument(
        "--skeleton", metavar="ASF|SUBJECT",
        help="render on this skeleton instead: an .asf path or a CMU subject id such as 35 "
        "(looked up in --data-dir); default the --asf skeleton",
    )
    p.add_argument(
        "--frames", type=frames_arg, metavar="START:STOP[:STEP]",
        help="AMC frame numbers START <= n < STOP, every STEP-th (default: every frame in the file); "
        "a frame number the file lacks is an error",
    )
    p.add_argument(
        "--format", choices=("json", "csv"), default="json",
        help="json: {markers, frames, positions_mm, skeleton}; csv: one row per frame and marker, "
        "columns frame,marker,x_mm,y_mm,z_mm (default json)",
    )
    p.add_argument("--out", metavar="FILE", help="write here instead of stdout (default: stdout)")
    add_data_dir(p)


def run_markers(args: argparse.Namespace) -> int:
    import numpy as np

    from . import kinematics
    from .acclaim import parse_amc, parse_asf

    check_cli_output(args.out, "--out", args.asf, args.amc, args.skeleton, make_parents=True)
    source = parse_asf(args.asf)
    motion = parse_amc(args.amc, source)
    if args.frames is not None:
        motion = motion.select(args.frames)
    target = source if args.skeleton is None else resolve_skeleton(args.skeleton, data_dir=args.data_dir)
    positions_mm = np.round(render_markers(target, motion), 4)
    frames = [int(n) for n in motion.frame_numbers]
    if args.format == "json":
        text = dumps_json({
            "markers": list(kinematics.MARKER_NAMES),
            "frames": frames,
            "positions_mm": positions_mm.tolist(),
            "skeleton": str(target.path),
        }, args.out or "-", indent=None)
    else:
        rows = ["frame,marker,x_mm,y_mm,z_mm"]
        for n, frame in zip(frames, positions_mm):
            rows.extend(f"{n},{name},{x:.4f},{y:.4f},{z:.4f}"
                        for name, (x, y, z) in zip(kinematics.MARKER_NAMES, frame))
        text = "\n".join(rows) + "\n"
    with output_stream(args.out) as fh:  # opened only once everything is computed
        fh.write(text)
    return 0


# ---------------------------------------------------------------- train


def configure_train(p: argparse.ArgumentParser) -> None:
    p.add_argument("--train", action="append", required=True, type=training_spec_arg,
                   metavar="TRIAL:START:STOP:STEP[:periodic|:rbf]",
                   help="one training activity (one root each); repeat for several.  The suffix names the "
                   "root's dynamics prior: periodic for a cycle such as a walk (the default), rbf for a "
                   "one-off motion such as a wave")
    p.add_argument("--skeleton", default="35", metavar="ASF|SUBJECT",
                   help="render every trial on this skeleton (default 35, as the paper)")
    p.add_argument("--out", required=True, metavar="MODEL", help="model file to write (.npz, no pickle)")
    p.add_argument("--iterations", type=int, default=DEFAULT_ITERATIONS,
                   help=f"L-BFGS iterations (default {DEFAULT_ITERATIONS})")
    p.add_argument("--seed", type=seed_arg, default=0,
                   help="seed of the initialisation jitter, 0 to 2^32-1 (default 0)")
    p.add_argument("--inducing", action="append", type=inducing_arg, metavar="M|NODE=M",
                   help="sparse GP nodes: M inducing inputs for every node (M; each activity's root too, "
                   "when it has more than M frames), or for one node (NODE=M, 0 for a full GP); repeatable, "
                   "the per-node ones override (default: full GPs)")
    p.add_argument("--approximation", choices=("vfe", "fitc", "dtc"), default="vfe",
                   help="the sparse nodes' likelihood: vfe (Titsias' bound, the default), fitc or dtc "
                   "(see the sparse-nodes page of the docs)")
    p.add_argument("--json", metavar="FILE",
                   help="write how the fit went here: {iterations, objective, fit_seconds, compile_seconds, "
                   "converged} (default: not written)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_data_dir(p)


def inducing_arg(text: str) -> tuple[str | None, int]:
    """argparse type of ``--inducing``: ``"40"`` -> ``(None, 40)``, ``"head=0"`` -> ``("head", 0)``."""
    node, sep, count = text.rpartition("=")
    try:
        m = int(count)
    except ValueError:
        m = -1
    if m < 0 or (sep and not node):
        raise argparse.ArgumentTypeError(f"expected M or NODE=M with M a whole number >= 0, got {text!r}")
    return (node if sep else None), m


def fit_config_from_args(args: argparse.Namespace):
    """The :class:`~hgp_ppl.state.FitConfig` of ``hgp-ppl train``'s options."""
    from .training import FitConfig

    whole = [m for node, m in args.inducing or () if node is None]
    per_node = tuple((node, m) for node, m in args.inducing or () if node is not None)
    return FitConfig(iterations=args.iterations, seed=args.seed, inducing=whole[-1] if whole else 0,
                     inducing_per_node=per_node, approximation=args.approximation)


def fit_stats_json(trained, seconds: float) -> dict:
    """``hgp-ppl train --json``: ``trained.stats`` (:class:`hgp_ppl.state.FitStats`)
    as JSON, or, while training does not record it, the same keys from the
    objective trace, with ``seconds`` (measured around the fit) as ``fit_seconds``
    and no compilation time told apart."""
    stats = getattr(trained, "stats", None)
    if stats is not None:
        return stats.to_json()
    # Fallback until fit() sets trained.stats (issue 11, the training rewrite): drop it then.
    return {"iterations": len(trained.objective) - 1, "objective": float(trained.objective[-1]),
            "fit_seconds": float(seconds), "compile_seconds": 0.0, "converged": bool(trained.converged)}


def run_train(args: argparse.Namespace) -> int:
    import numpy as np

    from .experiments.protocol import trial_spec
    from .hierarchy import cmu_tree
    from .model import HGPLVM
    from .training import fit

    prog = f"{PROG} train"
    if args.iterations < 1:
        raise UsageError("--iterations must be at least 1", prog=prog)
    if not is_stdout(args.json) and _same_path(args.json, args.out):
        raise UsageError("--json and --out name the same file", prog=prog)
    config = fit_config_from_args(args)
    names = cmu_tree().names
    for node, _ in config.inducing_per_node:
        if node not in names:
            raise UsageError(f"--inducing {node}=...: no such node (nodes: {', '.join(names)})", prog=prog)
    check_cli_output(args.out, "--out", args.skeleton, make_parents=False)  # before any work
    check_cli_output(args.json, "--json", args.skeleton)
    skeleton = resolve_skeleton(args.skeleton, data_dir=args.data_dir)
    trials = [load_trial_spec(spec, skeleton=skeleton, data_dir=args.data_dir) for spec, _ in args.train]
    inputs = [skeleton.path, *(p for t in trials for p in (t.motion.path, t.source_skeleton.path))]
    check_cli_output(args.out, "--out", *inputs, make_parents=False)  # nor any input file it read
    check_cli_output(args.json, "--json", *inputs)
    start = time.perf_counter()
    trained = fit(trials, config=config, dynamics=[d for _, d in args.train], progress=not args.quiet)
    stats = fit_stats_json(trained, time.perf_counter() - start)
    model = HGPLVM(trained, skeleton)
    err = np.asarray(model.reconstruction_error_mm())
    specs = [trial_spec(spec).text + ("" if d == "periodic" else f":{d}") for spec, d in args.train]
    model.save(args.out, extra={"train": specs})
    if args.json is not None:
        text = dumps_json(stats, args.json)  # strict JSON, like every --json
        with output_stream(args.json) as fh:
            fh.write(text)
    print(f"trained on {', '.join(specs)} ({trained.poses.shape[0]} frames, {len(trials)} roots)")
    if trained.inducing:
        sizes = ", ".join(f"{n} {len(z)}" for n, z in trained.inducing.items())
        print(f"sparse nodes ({config.approximation}, inducing inputs): {sizes}")
    print(f"final objective: {trained.objective[-1]:.6g} after {len(trained.objective) - 1} iterations"
          f"{' (converged)' if trained.converged else ''}")
    print(f"training reconstruction error: {err.mean():.2f} mm mean, {err.max():.2f} mm max")
    print(f"model written to {args.out}")
    return 0


def _same_path(a, b) -> bool:
    return os.path.realpath(os.fspath(a)) == os.path.realpath(os.fspath(b))


# ---------------------------------------------------------------- estimate


def configure_estimate(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", required=True, metavar="MODEL", help="a model file from 'hgp-ppl train'")
    p.add_argument("--test", type=trial_spec_arg, metavar="TRIAL:START:STOP:STEP",
                   help="the mocap frames to estimate, each independently (no default: give --test or --keypoints)")
    p.add_argument("--keypoints", metavar="FILE",
                   help="estimate from a 2D keypoint file instead of --test (COCO results JSON, or Human3.6M-17 "
                   ".npy/.npz; see --keypoint-format and --camera); the root position and heading are unknown (default: none, use --test)")
    p.add_argument("--keypoint-format", choices=("coco17", "h36m17"), default="coco17",
                   help="the --keypoints file's format (default coco17)")
    p.add_argument("--camera", metavar="CAM.json",
                   help="with --keypoints: the pinhole camera JSON (fx, fy, cx, cy in px; R, t world to camera, mm); "
                   "without it a weak-perspective camera whose scale is estimated (the output is then in the "
                   "image's frame: x right, y up, mm, the pelvis at depth 0; default: no camera)")
    p.add_argument("--track-passes", type=int, default=1, metavar="K",
                   help="with --keypoints: tracked passes after the first, each centring every frame's root and "
                   "heading priors on the running median of the last pass over ±5 frames (default 1; "
                   "0: every frame on its own); each pass spends the budget again")
    p.add_argument("--animation", metavar="OUT.gif",
                   help="with --keypoints: write an animated GIF of the keypoints with the projected estimate "
                   "over them, and a side view (default: none)")
    p.add_argument("--truth", type=trial_spec_arg, metavar="TRIAL:START:STOP:STEP",
                   help="with --keypoints: the mocap frames the keypoints show, for MPJPE and PA-MPJPE (mm; default: none, no 3D errors)")
    p.add_argument("--bvh", metavar="FILE", help="with --keypoints: write the estimated motion as BVH (mm) here (default: not written)")
    p.add_argument("--fps", type=float, default=30.0,
                   help="with --bvh: frames per second of the keypoint frames (default 30)")
    p.add_argument("--skeleton", metavar="ASF|SUBJECT",
                   help="render the test trial on this skeleton instead: an .asf path or a CMU subject id "
                   "(default: the model's own, saved in the model file)")
    p.add_argument("--sampler", default="apf",
                   help="a registered sampler (default apf; 'hgp-ppl samplers' lists them and their options)")
    p.add_argument("--budget", type=int, metavar="EVALS",
                   help="log-density evaluations per frame, for any sampler: each translates it into its own "
                   "options and the split is printed (the APF: EVALS/10 particles × 10 layers); default 1000, "
                   "the APF's 100 × 10")
    p.add_argument("--particles", type=int, metavar="N",
                   help="APF only: particles (default 100).  Other samplers read particles × layers as a budget; "
                   "prefer --budget")
    p.add_argument("--layers", type=int, metavar="R",
                   help="APF only: annealing layers (default 10; with --budget, the budget is split over R layers)")
    p.add_argument("--seed", type=seed_arg, default=0, help="random seed, 0 to 2^32-1 (default 0)")
    p.add_argument("--observation", choices=("3d", "2d"), default="3d",
                   help="3d markers, or their orthographic (z, y) image (default 3d)")
    p.add_argument("--missing", default="", metavar="MARKER,...", help=MISSING_HELP)
    p.add_argument("--backed-off", type=int, default=0, metavar="DEPTH",
                   help="run the sampler on the model with every edge into this tree depth cut, each node there "
                   "given a kernel-density prior over its training latents, so any sampler can recombine body "
                   "parts (default 0: the model itself; 1: the root's children; 2: the leaves)")
    p.add_argument("--refine", choices=REFINE_METHODS, default="none",
                   help="after the search, refine the best particles: 'latent' optimises the leaf latents, "
                   "'pose' the 50-D pose under the leaf GPs' predictive, 'pose-apf' a final annealed "
                   "dispersion and resampling in pose space (default none); its evaluations are counted")
    p.add_argument("--json", metavar="FILE", help="write the result as JSON here (default: not written)")
    p.add_argument("--quiet", action="store_true", help="no progress bar, no per-frame table")
    add_data_dir(p)


def _backed_off(model, depth: int, prog: str):
    """``model.backed_off(depth)``, a bad depth a UsageError (0: the model as it is)."""
    if depth == 0:
        return model
    try:
        return model.backed_off(depth)
    except ValueError as err:
        raise UsageError(f"--backed-off: {err}", prog=prog) from None


def run_estimate(args: argparse.Namespace) -> int:
    from samplers import base

    from .estimate import estimate, parse_missing
    from .model import HGPLVM

    prog = f"{PROG} estimate"
    if (args.particles is not None and args.particles < 2) or (args.layers is not None and args.layers < 1):
        raise UsageError("--particles must be at least 2 and --layers at least 1", prog=prog)
    if args.sampler not in base.available():
        raise UsageError(f"unknown sampler {args.sampler!r}; available: {', '.join(base.available())}", prog=prog)
    if args.budget is not None and (args.budget < 20 or args.particles is not None):
        raise UsageError("--budget must be at least 20 evaluations per frame, and goes without --particles",
                         prog=prog)
    budget_given = args.particles is not None or args.layers is not None or args.budget is not None
    if budget_given and getattr(base.get(args.sampler), "budget_options", None) is None:
        raise UsageError(f"sampler {args.sampler!r} does not say how to spend --budget/--particles/--layers (its "
                         "factory has no budget_options); run it without them", prog=prog)
    if args.keypoints is not None:
        return _estimate_keypoints(args, prog)
    if args.test is None:
        raise UsageError("give --test TRIAL:START:STOP:STEP (mocap frames) or --keypoints FILE", prog=prog)
    for option in ("camera", "truth", "bvh", "animation"):
        if getattr(args, option) is not None:
            raise UsageError(f"--{option} goes with --keypoints", prog=prog)
    missing = [m for m in args.missing.split(",") if m]
    parse_missing(missing)  # bad names fail before any work
    check_cli_output(args.json, "--json", args.model, args.skeleton)  # before any work
    model = HGPLVM.load(args.model)
    # The hypotheses are rendered on the model's skeleton; the truth should be too, unless asked otherwise.
    skeleton = model.skeleton if args.skeleton is None else args.skeleton
    model = _backed_off(model, args.backed_off, prog)
    trial = load_trial_spec(args.test, skeleton=skeleton, data_dir=args.data_dir)
    check_cli_output(args.json, "--json", trial.skeleton.path, trial.motion.path, trial.source_skeleton.path)
    prepared = _prepare_and_echo(model, args, prog)

    def rows(frames, errors):  # the per-frame table, a chunk at a time as the frames finish
        for i, f in enumerate(frames):
            print(f"{f:>7} {errors['optimistic_error_mm'][i]:11.1f} {errors['weighted_error_mm'][i]:9.1f} "
                  f"{errors['expected_error_mm'][i]:9.1f}", flush=True)

    if not args.quiet:
        print(f"{'frame':>7} {'optimistic':>11} {'weighted':>9} {'expected':>9}   (mm)", flush=True)
    result = estimate(model, trial, seed=args.seed, missing=missing, progress=not args.quiet, refine=args.refine,
                      prepared=prepared, on_frames=None if args.quiet else rows)
    out = result.to_json()
    print(f"{args.sampler}: {len(out['frames'])} frames, mean optimistic {out['optimistic_error_mm']:.1f} mm, "
          f"weighted {out['weighted_error_mm']:.1f} mm, expected pose {out['expected_error_mm']:.1f} mm; "
          f"{out['logdensity_evaluations']} log-density evaluations, {out['seconds']:.1f} s "
          f"(+ {out['compile_seconds']:.1f} s compilation)"
          + (f"; refinement '{out['refine']}': {out['refine_evaluations']} of those evaluations, "
             f"{out['refine_seconds']:.1f} s" if out.get("refine", "none") != "none" else ""))
    if args.json:
        text = dumps_json(out, args.json)  # strict JSON: a NaN is an error, not an invalid file
        with output_stream(args.json) as fh:
            fh.write(text)
    return 0


def _prepare_and_echo(model, args: argparse.Namespace, prog: str):
    """The sampler built for ``estimate``'s options, and its budget's split said
    on stderr (unless ``--quiet``): "emcee: 40 walkers × 12 ensembles ... = 960
    evaluations per frame"."""
    from samplers import base

    from .errors import DataError
    from .estimate import prepare, sampler_options

    try:
        prepared = prepare(model, args.sampler, particles=args.particles, layers=args.layers,
                           observation=args.observation, budget=args.budget)
        options = sampler_options(prepared[0], args.sampler, particles=args.particles, layers=args.layers,
                                  budget=args.budget)  # as prepare built them, on the bound model
    except DataError as err:
        raise UsageError(str(err), prog=prog) from None
    if not args.quiet:
        asked = f" (asked: {args.budget})" if args.budget is not None else ""
        print(f"budget: {base.describe_budget(args.sampler, prepared[0], options)}{asked}", file=sys.stderr)
    return prepared


def _estimate_keypoints(args: argparse.Namespace, prog: str) -> int:
    """``estimate --keypoints``: 2D keypoints through a camera (hgp_ppl.from_keypoints)."""
    from .camera import load_camera
    from .from_keypoints import estimate_keypoints
    from .keypoints import read_keypoints
    from .model import HGPLVM

    if args.test is not None or args.missing or args.observation != "3d" or args.backed_off:
        raise UsageError("--keypoints takes its frames and observed joints from the file: "
                         "drop --test, --missing, --observation and --backed-off", prog=prog)
    if not args.fps > 0:
        raise UsageError(f"--fps must be > 0, got {args.fps}", prog=prog)
    if args.track_passes < 0:
        raise UsageError(f"--track-passes must be >= 0, got {args.track_passes}", prog=prog)
    for value, option in ((args.json, "--json"), (args.bvh, "--bvh"), (args.animation, "--animation")):
        check_cli_output(value, option, args.model, args.keypoints, args.camera)
    keypoints = read_keypoints(args.keypoints, args.keypoint_format)
    camera = None if args.camera is None else load_camera(args.camera)
    model = HGPLVM.load(args.model)
    truth = None
    if args.truth is not None:
        truth = load_trial_spec(args.truth, skeleton=model.skeleton, data_dir=args.data_dir)
    result = estimate_keypoints(model, keypoints, camera, sampler=args.sampler, particles=args.particles,
                                layers=args.layers, seed=args.seed, refine=args.refine, truth=truth,
                                track={"passes": args.track_passes}, progress=not args.quiet)
    out = result.to_json()
    line = f"{args.sampler}: {len(out['frames'])} keypoint frames ({out['camera']} camera, " \
           f"{out['tracked_passes']} tracked pass(es))"
    if out.get("mpjpe_mm") is not None:
        line += f", MPJPE {out['mpjpe_mm']:.1f} mm"
    if out.get("pa_mpjpe_mm") is not None:
        line += f", PA-MPJPE {out['pa_mpjpe_mm']:.1f} mm"
    print(line)
    if args.animation:
        result.animate(args.animation, fps=args.fps, progress=not args.quiet)  # framed on the keypoints' extent
        print(f"animation written to {args.animation}")
    if args.bvh:
        result.write_bvh(args.bvh, args.fps)
        print(f"BVH written to {args.bvh} (millimetres, {args.fps:g} fps)")
    if args.json:
        text = dumps_json(out, args.json)
        with output_stream(args.json) as fh:
            fh.write(text)
    return 0


# ---------------------------------------------------------------- reproduce


def configure_reproduce(p: argparse.ArgumentParser) -> None:
    p.add_argument("experiment", choices=REPRODUCE_EXPERIMENTS,
                   help="novel-pose: §5.1, novel poses from 3D mocap; combined-pose: §5.2, walking whilst "
                   "waving from 9 points in 2D; occlusion: §5.3, occluded right arm and lost knee in 2D; "
                   "basis-activities: §6, leave-one-activity-out and a greedy choice of basis activities "
                   "(docs/basis-activities.md)")
    p.add_argument("--test", type=trial_spec_arg, metavar="TRIAL:START:STOP:STEP",
                   help="test frames (default: the protocol's, 35_01:1:358:4; not for basis-activities)")
    p.add_argument("--seeds", type=int, default=None,
                   help="APF seeds 0..K-1 (default 5; basis-activities 3)")
    p.add_argument("--training-seeds", type=int, default=1, metavar="K",
                   help="train the models from K seeds of the initialisation 0..K-1 and pool the runs, so the "
                   "spread covers training too (default 1; not for basis-activities)")
    p.add_argument("--pool", action="append", metavar="TRIAL:START:STOP:STEP[:periodic|:rbf]",
                   help="basis-activities only: one pool activity, its training frames; the validation frames "
                   "lie STEP/2 after every second of them (STEP even).  Repeat for each; default the six "
                   "activities of docs/basis-activities.md")
    p.add_argument("--inducing", type=int, default=None, metavar="M",
                   help="basis-activities only: inducing inputs per non-root node (FITC), 0 for full GPs (default 20)")
    p.add_argument("--min-gain", type=float, default=None, metavar="MM",
                   help="basis-activities only: stop the greedy selection when the best candidate improves the "
                   "validation error by less than MM mm (default 1)")
    p.add_argument("--particles", type=int, default=100, help="particles (default 100)")
    p.add_argument("--layers", type=int, default=10, help="annealing layers (default 10)")
    p.add_argument("--json", metavar="FILE", help="write the result as JSON here (default: not written)")
    p.add_argument("--plots", metavar="DIR", help="write the figures (PNG) here (default: none)")
    p.add_argument("--no-cache", action="store_true", help="retrain even if a cached model matches")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    add_data_dir(p)


def run_reproduce(args: argparse.Namespace) -> int:
    from .experiments import EXPERIMENTS, format_table

    prog = f"{PROG} reproduce"
    basis = args.experiment == "basis-activities"
    if args.seeds is None:
        args.seeds = 3 if basis else 5
    if args.seeds < 1 or args.particles < 2 or args.layers < 1 or args.training_seeds < 1:
        raise UsageError("--seeds must be >= 1, --training-seeds >= 1, --particles >= 2, --layers >= 1", prog=prog)
    given = [o for o, v in (("--pool", args.pool), ("--inducing", args.inducing), ("--min-gain", args.min_gain))
             if v is not None]
    if given and not basis:
        raise UsageError(f"{', '.join(given)}: only for basis-activities", prog=prog)
    if basis and (args.test is not None or args.training_seeds != 1):
        raise UsageError("basis-activities takes no --test or --training-seeds: it validates on the pool's own "
                         "frames (--pool) with one training seed", prog=prog)
    if basis and ((args.inducing is not None and args.inducing < 0)
                  or (args.min_gain is not None and not args.min_gain >= 0)):
        raise UsageError("--inducing must be >= 0 and --min-gain a number of mm >= 0", prog=prog)
    experiment, title = EXPERIMENTS[args.experiment]
    # Outputs are checked before the experiment runs; their folders (results/) are made.
    check_cli_output(args.json, "--json", make_parents=True)
    if args.plots:
        check_output_dir(args.plots, what="--plots")
    if basis:
        from .experiments.basis_activities import format_basis_table

        options = {k: v for k, v in (("pool", args.pool), ("inducing", args.inducing), ("min_gain", args.min_gain))
                   if v is not None}
        result = experiment(data_dir=args.data_dir, seeds=args.seeds, particles=args.particles, layers=args.layers,
                            plots_dir=args.plots, progress=not args.quiet, use_cache=not args.no_cache, **options)
    else:
        result = experiment(data_dir=args.data_dir, test=args.test, seeds=args.seeds, particles=args.particles,
                            layers=args.layers, plots_dir=args.plots, progress=not args.quiet,
                            use_cache=not args.no_cache, training_seeds=args.training_seeds)
    from .experiments.report import machine

    result["machine"] = machine()
    if basis:
        print(f"{title}: pool {', '.join(result['pool'])}")
        print(format_basis_table(result))
    else:
        print(f"{title}: train {', '.join(result['protocol']['train'])}; test {result['protocol']['test']}")
        print(format_table(result))
    if args.plots:
        print("figures: " + ", ".join(result["plots"]))
    if args.json:
        text = dumps_json(result, args.json)  # strict JSON: a NaN is an error, not an invalid file
        with output_stream(args.json) as fh:
            fh.write(text)
    return 0


# ---------------------------------------------------------------- compare


def _list_arg(kind: Callable, what: str):
    """argparse type: a comma-separated list of ``kind`` values."""
    def parse(text: str):
        items = [t.strip() for t in text.split(",") if t.strip()]
        if not items:
            raise argparse.ArgumentTypeError(f"expected a comma-separated list of {what}, got {text!r}")
        try:
            return [kind(t) for t in items]
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a comma-separated list of {what}, got {text!r}") from None
    return parse


def configure_compare(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", required=True, metavar="MODEL", help="a model file from 'hgp-ppl train'")
    p.add_argument("--test", required=True, type=lambda text: (text, trial_spec_arg(text)),
                   metavar="TRIAL:START:STOP:STEP", help="the frames, each independently")
    p.add_argument("--samplers", type=_list_arg(str, "sampler names"), default=["apf", "emcee", "smc"],
                   metavar="S,...", help="registered samplers (default apf,emcee,smc; also nuts, mala, ...)")
    p.add_argument("--budgets", type=_list_arg(int, "integers"), default=[1000, 4000], metavar="B,...",
                   help="log-density evaluations per frame (default 1000,4000): the APF's B/10 particles × 10 "
                   "layers, which every other sampler spends its own way")
    p.add_argument("--seeds", type=int, default=1, metavar="K", help="seeds 0..K-1 (default 1)")
    p.add_argument("--backed-off", type=_list_arg(int, "tree depths"), default=[0], metavar="D,...",
                   help="tree depths at which the model is backed off (see 'estimate --backed-off'; default 0)")
    p.add_argument("--refine", type=_list_arg(str, "refinement methods"), default=["none"], metavar="M,...",
                   help=f"refinements after the search, of {', '.join(REFINE_METHODS)} (default none)")
    p.add_argument("--observation", choices=("3d", "2d"), default="3d",
                   help="3d markers, or their orthographic (z, y) image (default 3d)")
    p.add_argument("--missing", default="", metavar="MARKER,...", help=MISSING_HELP)
    p.add_argument("--json", metavar="FILE", help="write every run as JSON here (default: not written)")
    p.add_argument("--plots", metavar="DIR", help="write the error-against-evaluations figures (PNG) here (default: none)")
    p.add_argument("--quiet", action="store_true", help="no progress bars, no per-run lines")
    add_data_dir(p)


def run_compare(args: argparse.Namespace) -> int:
    from .compare import compare, format_table, plot_error_vs_evaluations
    from .estimate import parse_missing
    from .model import HGPLVM

    prog = f"{PROG} compare"
    bad = [m for m in args.refine if m not in REFINE_METHODS]
    if bad:
        raise UsageError(f"--refine: {bad[0]!r} is not one of {', '.join(REFINE_METHODS)}", prog=prog)
    if args.seeds < 1:
        raise UsageError("--seeds must be at least 1", prog=prog)
    spec_text, spec = args.test
    missing = [m for m in args.missing.split(",") if m]
    parse_missing(missing)
    check_cli_output(args.json, "--json", args.model, make_parents=True)
    if args.plots:
        check_output_dir(args.plots, what="--plots")
    model = HGPLVM.load(args.model)
    for d in args.backed_off:
        _backed_off(model, d, prog)
    trial = load_trial_spec(spec, skeleton=model.skeleton, data_dir=args.data_dir)

    def row(run):
        if not args.quiet:
            print(f"{run['sampler']:<8} backed-off {run['backed_off']} refine {run['refine']:<8} budget "
                  f"{run['budget']:>6} seed {run['seed']}: optimistic {run['optimistic_error_mm']:.1f} mm, "
                  f"expected {run['expected_error_mm']:.1f} mm, {run['logdensity_evaluations']} evaluations, "
                  f"{run['seconds']:.1f} s", flush=True)

    result = compare(model, trial, samplers=args.samplers, budgets=args.budgets, seeds=args.seeds,
                     backed_off=args.backed_off, refine=args.refine, observation=args.observation, missing=missing,
                     progress=not args.quiet, on_run=row, test=spec_text)
    print(format_table(result))
    if args.plots:
        from pathlib import Path

        Path(args.plots).mkdir(parents=True, exist_ok=True)
        paths = []
        for error in ("optimistic_error_mm", "expected_error_mm"):
            path = Path(args.plots) / f"compare_{error.replace('_error_mm', '')}.png"
            plot_error_vs_evaluations(result, path, error=error)
            paths.append(str(path))
        result["plots"] = paths
        print("figures: " + ", ".join(paths))
    if args.json:
        text = dumps_json(result, args.json)
        with output_stream(args.json) as fh:
            fh.write(text)
    return 0


# ---------------------------------------------------------------- the table

# ---------------------------------------------------------------- samplers


def configure_samplers(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", metavar="FILE", help="write the list as JSON here instead, '-' for stdout (default: the text list only)")


def run_samplers(args: argparse.Namespace) -> int:
    """``hgp-ppl samplers``: every registered sampler, where it comes from, its options and defaults."""
    import inspect

    from samplers import base

    rows = []
    for name in base.available():
        try:
            factory = base.get(name)
        except Exception as err:  # noqa: BLE001  (a broken entry point: say so, list the rest)
            rows.append({"name": name, "origin": base.origin(name), "error": f"{type(err).__name__}: {err}"})
            continue
        doc = (inspect.getdoc(factory) or "").split("\n\n")[0].replace("\n", " ")
        doc = re.sub(r":\w+:`~?([^`]+)`", r"\1", doc).replace("``", "")  # reST roles and literals, as plain text
        rows.append({"name": name, "origin": base.origin(name), "summary": doc,
                     "options": {k: v if isinstance(v, (int, float, str, bool, type(None))) else repr(v)
                                 for k, v in base.options_of(name)},
                     "budget": "spends --budget" if getattr(factory, "budget_options", None) else
                               "has no budget translation: runs with its own options"})
    if args.json == "-":
        print(dumps_json({"samplers": rows}, "stdout"))
        return 0
    for r in rows:
        print(f"{r['name']}: {r['origin']}")
        if "error" in r:
            print(f"    cannot be loaded: {r['error']}")
            continue
        if r["summary"]:
            print(f"    {r['summary']}")
        opts = ", ".join(f"{k}={v}" for k, v in r["options"].items())
        print(f"    options (default): {opts or 'none'}")
        print(f"    {r['budget']}")
    if args.json:
        text = dumps_json({"samplers": rows}, args.json)
        with output_stream(args.json) as fh:
            fh.write(text)
    return 0


#: Subcommands: name -> Command(help, configure, run).
COMMANDS: dict[str, Command] = {
    "markers": Command("the 15 markers (mm) of AMC frames, as JSON or CSV", configure_markers, run_markers),
    "train": Command("train an H-GPLVM, one root per --train activity", configure_train, run_train),
    "samplers": Command("the registered samplers: where each comes from, its options and their defaults",
                        configure_samplers, run_samplers),
    "estimate": Command("estimate the poses of test frames with a sampler; errors in mm",
                        configure_estimate, run_estimate),
    "reproduce": Command("reproduce an experiment of the paper (novel-pose §5.1, combined-pose §5.2, "
                         "occlusion §5.3) or its §6 study of basis activities (basis-activities)",
                         configure_reproduce, run_reproduce),
    "project": Command("2D keypoints of mocap frames through a pinhole camera, as a COCO-17 or Human3.6M-17 file",
                       configure_project, run_project),
    "compare": Command("every combination of samplers, budgets, backed-off depths and refinements on the same "
                       "frames: a table, JSON and error-against-evaluations plots", configure_compare, run_compare),
}


def build_parser() -> ArgumentParser:
    parser = ArgumentParser(prog=PROG, description="3D human pose estimation with the hierarchical GP-LVM.")
    parser.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    add_compilation_cache(parser)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, cmd in COMMANDS.items():
        p = sub.add_parser(name, help=cmd.help, description=cmd.help)
        cmd.configure(p)
        add_compilation_cache(p, after_command=True)
        p.set_defaults(_run=cmd.run, _prog=f"{PROG} {name}")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``hgp-ppl`` with ``argv`` (default ``sys.argv[1:]``); returns the exit status."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except UsageError as err:
        return report(err.prog, err)
    except SystemExit as done:  # --help, --version
        return done.code if isinstance(done.code, int) else (0 if done.code is None else 2)
    prefer_fast_compilation()  # before JAX starts its backend: XLA reads its flags once
    use_compilation_cache(args)
    try:
        return run_guarded(args._run, args, prog=args._prog)
    finally:  # the kept traced searches are the command's, not the caller's (cli.main in a Python session)
        if "samplers.sharding" in sys.modules:
            sys.modules["samplers.sharding"].enable_export_cache(None)


if __name__ == "__main__":
    sys.exit(main())
