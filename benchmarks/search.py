"""End-to-end timing of the §5.1 reproduction and search throughput.

Prints three tables:

1. the stages of one reproduction from an empty cache: training (H-GPLVM,
   GPDMs), compilation, search;
2. APF search throughput on the 90 test frames: frames/s and log-likelihood
   evaluations/s after compilation, for a few particle counts;
3. APF against emcee at equal numbers of log-density evaluations on the same
   frames: the errors each reaches and its time.

    python benchmarks/search.py [--data-dir DIR] [--frames 35_01:1:358:4] [--emcee-frames 12]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import numpy as np


def stages(data_dir):
    from hgp_ppl.experiments import novel_pose

    with tempfile.TemporaryDirectory() as cache:
        old = os.environ.get("HGP_PPL_CACHE_DIR")
        os.environ["HGP_PPL_CACHE_DIR"] = cache
        start = time.perf_counter()
        try:
            r = novel_pose(data_dir=data_dir, seeds=1, progress=False)
        finally:
            if old is None:
                os.environ.pop("HGP_PPL_CACHE_DIR")
            else:
                os.environ["HGP_PPL_CACHE_DIR"] = old
        total = time.perf_counter() - start
    print("\n1. one §5.1 reproduction (1 seed), empty cache")
    print(f"{'stage':<56}{'seconds':>10}")
    for k, v in r["stage_seconds"].items():
        print(f"{k:<56}{v:>10.2f}")
    for m in ("hgplvm_apf", "gpdm_apf"):
        print(f"{m + ': compilation':<56}{r['methods'][m]['compile_seconds']:>10.2f}")
    print(f"{'total':<56}{total:>10.2f}")


def throughput(model, trial):
    from hgp_ppl.estimate import estimate, prepare

    print("\n2. APF search over the test frames, after compilation")
    print(f"{'particles':>10}{'layers':>8}{'frames/s':>12}{'evaluations/s':>16}{'optimistic mm':>15}")
    for n in (50, 100, 200):
        prepared = prepare(model, "apf", particles=n, layers=10)
        r = estimate(model, trial, seed=0, progress=False, prepared=prepared)
        print(f"{n:>10}{10:>8}{len(trial) / r.seconds:>12.1f}{r.logdensity_evaluations / r.seconds:>16,.0f}"
              f"{np.mean(r.optimistic_error_mm):>15.1f}")


def apf_vs_emcee(model, trial):
    from hgp_ppl.estimate import estimate

    print(f"\n3. APF vs emcee at equal log-density evaluations ({len(trial)} frames)")
    print(f"{'sampler':<8}{'evals/frame':>12}{'optimistic':>12}{'weighted':>10}{'expected':>10}{'search s':>10}"
          f"{'compile s':>11}")
    for budget in ((100, 10), (100, 40)):
        for s in ("apf", "emcee"):
            r = estimate(model, trial, sampler=s, particles=budget[0], layers=budget[1], seed=0, progress=False)
            j = r.to_json()
            print(f"{s:<8}{j['logdensity_evaluations'] // len(trial):>12}{j['optimistic_error_mm']:>12.1f}"
                  f"{j['weighted_error_mm']:>10.1f}{j['expected_error_mm']:>10.1f}{j['seconds']:>10.1f}"
                  f"{j['compile_seconds']:>11.1f}")


def main(args):
    from hgp_ppl.data import load_trial, parse_trial_spec
    from hgp_ppl.experiments.protocol import NOVEL_POSE, trained_models

    stages(args.data_dir)
    hg, _, trials, _ = trained_models(NOVEL_POSE, data_dir=args.data_dir, progress=False)
    name, frames = parse_trial_spec(args.frames)
    trial = load_trial(name, frames, skeleton=trials[0].skeleton, data_dir=args.data_dir)
    throughput(hg, trial)
    step = max(1, len(trial) // args.emcee_frames)
    short = load_trial(name, list(trial.frame_numbers[::step][: args.emcee_frames]), skeleton=trials[0].skeleton,
                       data_dir=args.data_dir)
    apf_vs_emcee(hg, short)


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data-dir", default=None)
    p.add_argument("--frames", default="35_01:1:358:4")
    p.add_argument("--emcee-frames", type=int, default=12)
    main(p.parse_args())
