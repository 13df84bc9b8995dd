"""End-to-end timing of the §5.1 reproduction and search throughput.

Prints three tables:

1. the stages of one reproduction from an empty cache: training (H-GPLVM,
   GPDMs), compilation, search;
2. APF search throughput on the 90 test frames: frames/s and log-likelihood
   evaluations/s after compilation, for a few particle counts;
3. APF against emcee at equal numbers of log-density evaluations on the same
   frames: the errors each reaches and its time;
4. the APF's frames over 1 and 2 devices (``run_frames`` shards the frames
   over ``jax.devices()``, samplers/sharding.py): host CPU devices made with
   ``XLA_FLAGS=--xla_force_host_platform_device_count=D``, each count in a
   subprocess of its own (XLA reads the flag when it starts).  They share the
   machine's cores, which one device already uses (XLA's threads): this checks
   the sharded search and its overhead, not what two GPUs gain (docs/gpus.md).

    python benchmarks/search.py [--data-dir DIR] [--frames 35_01:1:358:4] [--emcee-frames 12]
                                [--tables 1,2,3,4] [--devices 1,2] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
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


def throughput(model, trial, repeats=3):
    """Table 2: the best of ``repeats`` timed searches per particle count (the
    machine may be shared), and all of them; rows for the JSON."""
    from hgp_ppl.estimate import estimate, prepare

    print("\n2. APF search over the test frames, after compilation")
    print(f"{'particles':>10}{'layers':>8}{'frames/s':>12}{'evaluations/s':>16}{'optimistic mm':>15}")
    rows = []
    for n in (50, 100, 200):
        prepared = prepare(model, "apf", particles=n, layers=10)
        estimate(model, trial, seed=0, progress=False, prepared=prepared)  # compiles
        runs = [estimate(model, trial, seed=0, progress=False, prepared=prepared) for _ in range(repeats)]
        secs = sorted(r.seconds + r.compile_seconds for r in runs)  # compiled already: every chunk is search
        r = runs[0]
        rows.append({"particles": n, "layers": 10, "devices": 1, "frames": len(trial),
                     "evaluations": r.logdensity_evaluations, "seconds": secs,
                     "optimistic_mm": float(np.mean(r.optimistic_error_mm))})
        print(f"{n:>10}{10:>8}{len(trial) / secs[0]:>12.1f}{r.logdensity_evaluations / secs[0]:>16,.0f}"
              f"{rows[-1]['optimistic_mm']:>15.1f}")
    return rows


def format_table(result: dict) -> str:
    """The JSON of ``--json`` as a Markdown table: the best and slowest of the
    timed runs of each row (a busy machine shows as a spread)."""
    lines = ["| particles × layers | devices | frames/s | log-density evaluations/s |", "|---|---|---|---|"]
    for r in result["rows"]:
        best, worst = min(r["seconds"]), max(r["seconds"])
        dev = "1" if r["devices"] == 1 else f"{r['devices']} host devices"
        rate = (f"{r['evaluations'] / best:,.0f}" if worst <= best * 1.05
                else f"{r['evaluations'] / worst:,.0f}–{r['evaluations'] / best:,.0f}")
        fps = (f"{r['frames'] / best:.0f}" if worst <= best * 1.05
               else f"{r['frames'] / worst:.0f}–{r['frames'] / best:.0f}")
        lines.append(f"| {r['particles']} × {r['layers']} | {dev} | {fps} | {rate} |")
    return "\n".join(lines)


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


def devices_worker(args):
    """In a subprocess started by :func:`over_devices`: the APF (100 particles,
    10 layers) over the frames, once to compile, then the best of three timed
    runs (the machine may be shared); one JSON line."""
    import jax

    from hgp_ppl.data import load_trial, parse_trial_spec
    from hgp_ppl.estimate import estimate, prepare
    from hgp_ppl.model import HGPLVM

    hg = HGPLVM.load(args.model)
    name, frames = parse_trial_spec(args.frames)
    trial = load_trial(name, frames, skeleton=hg.skeleton, data_dir=args.data_dir)
    prepared = prepare(hg, "apf", particles=100, layers=10)
    estimate(hg, trial, seed=0, progress=False, prepared=prepared)  # compiles
    runs = [estimate(hg, trial, seed=0, progress=False, prepared=prepared) for _ in range(3)]
    seconds = sorted(r.seconds + r.compile_seconds for r in runs)  # compiled already: every chunk is search
    r = runs[0]
    print(json.dumps({"devices": jax.device_count(), "kind": jax.devices()[0].device_kind,
                      "frames": len(trial), "seconds": seconds, "evaluations": r.logdensity_evaluations,
                      "optimistic": float(np.mean(r.optimistic_error_mm)),
                      "expected": float(np.mean(r.expected_error_mm))}))


def over_devices(model, frames_spec, data_dir, counts):
    print("\n4. APF (100 particles, 10 layers) over host CPU devices, after compilation "
          "(the devices share the same cores)")
    print(f"{'devices':>8}{'frames/s':>12}{'evaluations/s':>16}{'speed-up':>10}{'optimistic mm':>15}"
          f"{'expected mm':>13}")
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "hgplvm.npz")
        model.save(path)
        first, rows = None, []
        for d in counts:
            flags = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count={d}"
            cmd = [sys.executable, os.path.abspath(__file__), "--devices-worker", "--model", path,
                   "--frames", frames_spec, *(["--data-dir", str(data_dir)] if data_dir else [])]
            done = subprocess.run(cmd, env=dict(os.environ, XLA_FLAGS=flags, JAX_PLATFORMS="cpu"),
                                  capture_output=True, text=True, check=False)
            if done.returncode != 0:
                print(f"{d:>8}  failed: {done.stderr.strip().splitlines()[-1:]}")
                continue
            r = json.loads(done.stdout.strip().splitlines()[-1])
            best = r["seconds"][0]
            first = first or best
            print(f"{r['devices']:>8}{r['frames'] / best:>12.1f}{r['evaluations'] / best:>16,.0f}"
                  f"{first / best:>10.2f}{r['optimistic']:>15.2f}{r['expected']:>13.2f}")
            rows.append({"particles": 100, "layers": 10, "devices": r["devices"], "frames": r["frames"],
                         "evaluations": r["evaluations"], "seconds": r["seconds"], "optimistic_mm": r["optimistic"]})
    return rows


def main(args):
    from hgp_ppl.data import load_trial, parse_trial_spec
    from hgp_ppl.experiments.protocol import NOVEL_POSE, trained_models

    if args.devices_worker:
        return devices_worker(args)
    tables = {int(t) for t in args.tables.split(",")}
    if 1 in tables:
        stages(args.data_dir)
    if not tables & {2, 3, 4}:
        return None
    hg, _, trials, _ = trained_models(NOVEL_POSE, data_dir=args.data_dir, progress=False)
    name, frames = parse_trial_spec(args.frames)
    trial = load_trial(name, frames, skeleton=trials[0].skeleton, data_dir=args.data_dir)
    rows = []
    if 2 in tables:
        rows += throughput(hg, trial)
    if 3 in tables:
        step = max(1, len(trial) // args.emcee_frames)
        short = load_trial(name, list(trial.frame_numbers[::step][: args.emcee_frames]),
                           skeleton=trials[0].skeleton, data_dir=args.data_dir)
        apf_vs_emcee(hg, short)
    if 4 in tables:
        rows += over_devices(hg, args.frames, args.data_dir, [int(d) for d in args.devices.split(",")])
    if args.json and rows:
        from hgp_ppl.experiments.report import machine
        from hgp_ppl.files import write_json

        write_json(args.json, {"frames": args.frames, "rows": rows, "machine": machine()})
        print(f"\nwritten to {args.json}")
    return None


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data-dir", default=None)
    p.add_argument("--frames", default="35_01:1:358:4")
    p.add_argument("--emcee-frames", type=int, default=12)
    p.add_argument("--tables", default="1,2,3,4", help="which tables to print (comma-separated)")
    p.add_argument("--devices", default="1,2", help="host device counts of table 4 (comma-separated)")
    p.add_argument("--json", help="write the rows of tables 2 and 4 to this file (docs/performance.md prints it)")
    p.add_argument("--devices-worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--model", help=argparse.SUPPRESS)
    main(p.parse_args())
