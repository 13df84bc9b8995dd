"""The refinement stage (hgp_ppl/refine.py, docs/refinement.md) on the paper's experiments.

Prints, per method, the mean optimistic / weighted / expected-pose errors (mm,
3D, over all test frames and seeds, ± the sd over seeds) and the log-density
evaluations per frame, for the APF alone and the APF followed by each
refinement:

- ``--experiment novel-pose`` (§5.1): the default H-GPLVM of
  ``trained_models(NOVEL_POSE)`` (the cached model), the 90 frames of
  35_01:1:358:4 observed as noise-free 3D markers, 100 particles × 10 layers;
- ``--experiment combined-pose`` (§5.2 analogue): the walk-whilst-waving test
  of hgp_ppl/experiments/combined_pose.py, 9 points in 2D (orthographic, 10 mm
  noise), errors still in 3D.

    python benchmarks/refinement.py [--experiment novel-pose] [--seeds 2] [--methods none,latent,pose@latent_first=false]
                                    [--options '{"steps": 60}'] [--json rows.json]
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np

ERRORS = ("optimistic_error_mm", "weighted_error_mm", "expected_error_mm")


def setup(experiment: str):
    """(model, trial, masks, observation model, noise) of the experiment."""
    from hgp_ppl.experiments import protocol as P

    if experiment == "novel-pose":
        _, trial = P.protocol_with_test(P.NOVEL_POSE, None, seeds=1, particles=100, layers=10)
        model = P.trained_models(P.NOVEL_POSE, progress=False).hgplvm
        masks, obs, noise = None, "3d", None
    elif experiment == "combined-pose":
        from hgp_ppl.data import load_trial, splice
        from hgp_ppl.observation import Orthographic2D
        from hgp_ppl.pose import LEAF_BONES

        _, walk = P.protocol_with_test(P.COMBINED_POSE, None, seeds=1, particles=100, layers=10)
        donor = P.trial_spec(P.WAVE_DONOR)
        wave = load_trial(donor.name, donor.frames, skeleton=P.COMBINED_POSE.skeleton)
        trial = splice(walk, wave, LEAF_BONES["left_arm"], name=f"{walk.name} waving")
        model = P.trained_models(P.COMBINED_POSE, progress=False).hgplvm
        masks = np.tile(P.marker_mask(visible=P.NINE_POINTS), (len(trial), 1))
        obs, noise = Orthographic2D(sigma_mm=10.0), 10.0
    else:
        raise SystemExit(f"unknown experiment {experiment!r}")
    return model, trial, masks, obs, noise


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--experiment", default="novel-pose", choices=("novel-pose", "combined-pose"))
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--methods", default="none,latent,pose,pose-apf,pose@latent_first=false",
                        help="comma-separated; METHOD@OPTION=JSON;... gives a method options of its own")
    parser.add_argument("--options", default="{}", help="JSON: RefineConfig options for every method")
    parser.add_argument("--json", default=None, help="also write the rows to this file")
    args = parser.parse_args(argv)

    from hgp_ppl.estimate import estimate, prepare

    model, trial, masks, obs, noise = setup(args.experiment)
    prepared = prepare(model, "apf", particles=100, layers=10, observation=obs)
    options = json.loads(args.options)
    rows = []
    for spec in args.methods.split(","):
        # "pose@latent_first=true": a method with options of its own on top of --options
        method, _, extra = spec.partition("@")
        own = dict(options, **{k: json.loads(v) for k, v in (kv.split("=") for kv in extra.split(";") if kv)})
        runs = []
        for seed in range(args.seeds):
            start = time.perf_counter()
            runs.append(estimate(model, trial, seed=seed, masks=masks, noise_mm=noise, progress=False,
                                 prepared=prepared, refine=method,
                                 refine_options=own if method != "none" else None))
            print(f"  {spec} seed {seed}: {time.perf_counter() - start:.0f} s", flush=True)
        means = {k: [float(np.mean(getattr(r, k))) for r in runs] for k in ERRORS}
        frames = len(runs[0].frames)
        rows.append({
            "method": "APF" if method == "none" else f"APF + {method}" + (f" ({extra})" if extra else ""),
            **{k: float(np.mean(v)) for k, v in means.items()},
            **{f"{k}_sd": float(np.std(v, ddof=1)) if len(v) > 1 else 0.0 for k, v in means.items()},
            "evaluations_per_frame": float(np.mean([r.logdensity_evaluations for r in runs])) / frames,
            "refine_evaluations_per_frame": float(np.mean([r.refine_evaluations for r in runs])) / frames,
            "search_seconds": float(np.mean([r.seconds for r in runs])),
            "refine_seconds": float(np.mean([r.refine_seconds for r in runs])),
            "refine_compile_seconds": float(runs[0].refine_compile_seconds),
        })
    print(f"\n{args.experiment}: {frames} frames, {args.seeds} seeds, APF 100 particles × 10 layers, "
          f"refine options {options or 'defaults'}; {platform.machine()} CPU, {__import__('os').cpu_count()} cores")
    print("| method | optimistic (mm) | weighted (mm) | expected pose (mm) | evaluations / frame "
          "(refinement) | refine s (run / compile) |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        cells = " | ".join(f"{r[k]:.1f} ± {r[k + '_sd']:.1f}" for k in ERRORS)
        print(f"| {r['method']} | {cells} | {r['evaluations_per_frame']:.0f} ({r['refine_evaluations_per_frame']:.0f})"
              f" | {r['refine_seconds']:.1f} / {r['refine_compile_seconds']:.1f} |")
    if args.json:
        from hgp_ppl.files import write_json

        write_json(args.json, rows)


if __name__ == "__main__":
    main()
