"""Sparse nodes against full GPs on §5.1 (novel poses from 3D mocap), in one run.

For each setting — full GPs, then M inducing inputs per node with each sparse
likelihood — trains the §5.1 H-GPLVM (two activities, 80 frames) and runs the
§5.1 search (APF, 100 particles × 10 layers, seeds 0..K-1) on 35_01:1:358:4::

    python benchmarks/sparse_nodes.py --inducing 40 --json docs/results/sparse_novel_pose.json

docs/sparse-gp.md prints its table from that file (errors only: the times in the
JSON were taken with other work running; benchmarks/many_activities.py times
training).
"""

from __future__ import annotations

import argparse
import json
import time


def main(argv=None) -> int:
    from hgp_ppl.experiments.novel_pose import novel_pose
    from hgp_ppl.experiments.report import machine
    from hgp_ppl.sparse import APPROXIMATIONS
    from hgp_ppl.state import FitConfig

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--inducing", type=int, nargs="+", default=[40], help="inducing counts (default 40)")
    ap.add_argument("--approximations", nargs="+", default=list(APPROXIMATIONS), choices=APPROXIMATIONS)
    ap.add_argument("--seeds", type=int, default=5, help="APF seeds 0..K-1 (default 5)")
    ap.add_argument("--training-seeds", type=int, default=2,
                    help="train each setting from seeds 0..K-1 and pool the runs (default 2)")
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args(argv)
    settings = [(0, "full")] + [(m, a) for m in args.inducing for a in args.approximations]
    rows = []
    for m, approximation in settings:
        config = FitConfig() if m == 0 else FitConfig(inducing=m, approximation=approximation)
        start = time.perf_counter()
        result = novel_pose(fit_config=config, seeds=args.seeds, training_seeds=args.training_seeds,
                            progress=False, use_cache=False)
        hg = result["methods"]["hgplvm_apf"]
        row = {"inducing": m, "approximation": approximation, "wall_seconds": time.perf_counter() - start,
               "train_seconds": hg["timings"]["train_seconds"], "search_seconds": hg["seconds"]}
        for key in ("optimistic_error_mm", "weighted_error_mm", "expected_error_mm"):
            row[key], row[key + "_sd"] = hg[key], hg[key + "_sd"]
        rows.append(row)
        print(json.dumps(row), flush=True)
    result = {"protocol": "novel-pose", "seeds": args.seeds, "training_seeds": args.training_seeds, "rows": rows,
              "machine": machine()}
    print(format_table(result))
    if args.json:
        from hgp_ppl.files import write_json

        write_json(args.json, result)
    return 0


def format_table(result) -> str:
    """The Markdown table docs/sparse-gp.md prints from the JSON."""
    from hgp_ppl.experiments.published import mean_sd
    from hgp_ppl.experiments.runner import ERRORS

    full = next(r for r in result["rows"] if r["inducing"] == 0)
    lines = ["| nodes | optimistic (mm) | weighted (mm) | expected (mm) | optimistic − full (mm) |",
             "|---|---|---|---|---|"]
    for r in result["rows"]:
        name = "full GPs" if r["inducing"] == 0 else f"M = {r['inducing']}, {r['approximation']}"
        lines.append(f"| {name} | " + " | ".join(mean_sd(r, e) for e in ERRORS)
                     + f" | {r['optimistic_error_mm'] - full['optimistic_error_mm']:+.1f} |")
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
