"""One H-GPLVM over many activities: sparse nodes against full GPs, side by side.

Trains, in one process and on the same data, the six-activity model below with
sparse nodes (each ``--inducing M`` with each of ``--approximations``) and with
full GPs, and the paper's two-activity
§5.1 model; then recovers the §5.1 test frames (35_01:1:358:4, 3D markers, APF
defaults) with each over several seeds.  Prints a table and, with ``--json``,
writes it (docs/sparse-gp.md is generated from that file)::

    python benchmarks/many_activities.py --inducing 40 100 --approximations vfe fitc --seeds 5 \
        --json docs/results/many_activities.json

``--no-full`` skips the full-GP six-activity model (minutes of training).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

#: Six activities, 799 frames: the two §5.1 walking cycles, §5.2's slow walk cycle, the
#: wave, standing with the left arm raised and a long one-off trial.
SIX_ACTIVITIES = (
    "86_07:2052:2212:4",
    "91_26:1288:1448:4",
    "08_11:133:313:4",
    "143_25:202:360:2:rbf",
    "49_18:1:1100:4:rbf",
    "143_unknown:1:1279:4:rbf",
)
TWO_ACTIVITIES = ("86_07:2052:2212:4", "91_26:1288:1448:4")
TEST = "35_01:1:358:4"


def train(specs, config, progress):
    from hgp_ppl.data import parse_training_spec
    from hgp_ppl.model import HGPLVM
    from hgp_ppl.training import fit, load_training_trials

    trials = load_training_trials(specs)
    start = time.perf_counter()
    trained = fit(trials, config=config, dynamics=[parse_training_spec(s)[1] for s in specs], progress=progress)
    wall = time.perf_counter() - start
    return HGPLVM(trained, trials[0].skeleton), trained, wall


def recover(model, trial, seeds, progress):
    from hgp_ppl.estimate import estimate, prepare

    prepared = prepare(model, "apf", particles=100, layers=10)
    runs = [estimate(model, trial, seed=s, progress=progress, prepared=prepared) for s in range(seeds)]
    out = {}
    for key in ("optimistic_error_mm", "weighted_error_mm", "expected_error_mm"):
        values = [float(np.mean(getattr(r, key))) for r in runs]
        out[key], out[key + "_sd"] = float(np.mean(values)), float(np.std(values))
    out["search_seconds"] = float(np.mean([r.seconds for r in runs]))
    return out


def main(argv=None) -> int:
    from hgp_ppl.data import load_trial
    from hgp_ppl.experiments.report import machine
    from hgp_ppl.state import FitConfig

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--inducing", type=int, nargs="+", default=[100],
                    help="inducing inputs per node, one sparse model each (default 100)")
    ap.add_argument("--approximations", nargs="+", default=["vfe"], choices=("vfe", "fitc", "dtc"),
                    help="sparse likelihoods, one sparse model each (default vfe)")
    ap.add_argument("--seeds", type=int, default=3, help="APF seeds 0..K-1 (default 3)")
    ap.add_argument("--no-full", action="store_true", help="skip the six-activity model with full GPs")
    ap.add_argument("--no-two", action="store_true", help="skip the two-activity reference model")
    ap.add_argument("--json", metavar="FILE")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    progress = not args.quiet
    test = load_trial(TEST.split(":")[0], range(1, 358, 4), skeleton="35")
    rows = []
    plan = [] if args.no_two else [("two activities, full GPs (§5.1)", TWO_ACTIVITIES, FitConfig())]
    for m in args.inducing:
        for a in args.approximations:
            plan.append((f"six activities, sparse M = {m} ({a})", SIX_ACTIVITIES,
                         FitConfig(inducing=m, approximation=a)))
    if not args.no_full:
        plan.append(("six activities, full GPs", SIX_ACTIVITIES, FitConfig()))
    for label, specs, config in plan:
        model, trained, wall = train(specs, config, progress)
        row = {"model": label, "train": list(specs), "frames": int(trained.poses.shape[0]),
               "activities": len(specs), "inducing": config.inducing, "approximation": config.approximation,
               "compile_seconds": trained.stats.compile_seconds, "fit_seconds": trained.stats.fit_seconds,
               "train_wall_seconds": wall, "iterations": trained.stats.iterations}
        row.update(recover(model, test, args.seeds, progress))
        rows.append(row)
        print(json.dumps(row), flush=True)
    result = {"test": TEST, "seeds": args.seeds, "rows": rows, "machine": machine()}
    print(format_table(result))
    if args.json:
        from hgp_ppl.files import write_json

        write_json(args.json, result)
    return 0


def format_table(result) -> str:
    """The benchmark's Markdown table (docs/sparse-gp.md prints it from the JSON)."""
    from hgp_ppl.experiments.published import mean_sd
    from hgp_ppl.experiments.runner import ERRORS

    lines = [("| model | frames | compile (s) | fit (s) | optimistic (mm) | weighted (mm) | expected (mm) | "
              "search per seed (s) |"), "|---|---|---|---|---|---|---|---|"]
    for r in result["rows"]:
        lines.append(f"| {r['model']} | {r['frames']} | {r['compile_seconds']:.1f} | {r['fit_seconds']:.1f} | "
                     + " | ".join(mean_sd(r, e) for e in ERRORS) + f" | {r['search_seconds']:.1f} |")
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
