"""The sampler comparison (``hgp_ppl.compare``) on the paper's protocols.

``hgp-ppl compare`` takes a model file and a trial spec; the §5.2 analogue
needs more (a spliced test trial, the 9 observed points, 10 mm of 2D noise),
so this script builds each experiment's model and observations as its
reproduction does (hgp_ppl/experiments) and runs the same comparison,
writing the JSON that docs/compare.md's tables are generated from
(``python -m hgp_ppl.compare FILE.json`` prints one).

    python benchmarks/compare_paper.py --experiment combined-pose --json results/compare_combined_pose.json
        [--samplers apf,emcee,smc,nuts,mala] [--budgets 1000,4000] [--seeds 2] [--backed-off 0,2]
        [--refine none,pose] [--data-dir DIR] [--plots DIR] [--update EARLIER.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def setup(experiment: str, data_dir=None):
    """(model, trial, observation kind, masks, noise_mm, test spec) of an experiment's protocol."""
    from hgp_ppl.data import load_trial, splice
    from hgp_ppl.experiments.protocol import (
        COMBINED_POSE,
        NINE_POINTS,
        NOVEL_POSE,
        WAVE_DONOR,
        marker_mask,
        protocol_with_test,
        trained_models,
        trial_spec,
    )
    from hgp_ppl.pose import LEAF_BONES

    if experiment == "novel-pose":
        protocol, trial = protocol_with_test(NOVEL_POSE, None, seeds=1, particles=100, layers=10, data_dir=data_dir)
        return trained_models(protocol, data_dir=data_dir, progress=False).hgplvm, trial, "3d", None, None, protocol.test
    protocol, walk = protocol_with_test(COMBINED_POSE, None, seeds=1, particles=100, layers=10, data_dir=data_dir)
    donor = trial_spec(WAVE_DONOR)
    wave = load_trial(donor.name, donor.frames, skeleton=protocol.skeleton, data_dir=data_dir)
    trial = splice(walk, wave, LEAF_BONES["left_arm"], name=f"{walk.name} waving")
    masks = np.tile(marker_mask(visible=NINE_POINTS), (len(trial), 1))
    model = trained_models(protocol, data_dir=data_dir, progress=False).hgplvm
    return model, trial, "2d", masks, 10.0, f"{protocol.test} waving ({WAVE_DONOR}), 9 points, 2D"


def main(args):
    from hgp_ppl.compare import compare, format_table, plot_error_vs_evaluations

    model, trial, observation, masks, noise, test = setup(args.experiment, args.data_dir)
    split = lambda text, kind=str: [kind(t) for t in text.split(",") if t]
    result = compare(model, trial, samplers=split(args.samplers), budgets=split(args.budgets, int), seeds=args.seeds,
                     backed_off=split(args.backed_off, int), refine=split(args.refine), observation=observation,
                     masks=masks, noise_mm=noise, progress=False, test=test,
                     on_run=lambda r: print(f"  {r['sampler']} backed-off {r['backed_off']} refine {r['refine']} "
                                            f"budget {r['budget']} seed {r['seed']}: "
                                            f"{r['optimistic_error_mm']:.1f} / {r['expected_error_mm']:.1f} mm",
                                            flush=True))
    result["experiment"] = args.experiment
    if args.update:  # replace the runs of this grid in an earlier JSON, keep its others
        old = json.loads(Path(args.update).read_text())
        key = lambda r: (r["sampler"], r["backed_off"], r["refine"], r["budget"], r["seed"])
        new = {key(r) for r in result["runs"]}
        result["runs"] = [r for r in old["runs"] if key(r) not in new] + result["runs"]
    print(format_table(result))
    if args.plots:
        Path(args.plots).mkdir(parents=True, exist_ok=True)
        for error in ("optimistic_error_mm", "expected_error_mm"):
            plot_error_vs_evaluations(result, Path(args.plots) / f"compare_{args.experiment}_{error[:-9]}.png",
                                      error=error)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--experiment", choices=("novel-pose", "combined-pose"), default="combined-pose")
    p.add_argument("--samplers", default="apf,emcee,smc,nuts,mala")
    p.add_argument("--budgets", default="1000,4000")
    p.add_argument("--seeds", type=int, default=2)
    p.add_argument("--backed-off", default="0,2")
    p.add_argument("--refine", default="none,pose")
    p.add_argument("--data-dir", default=None)
    p.add_argument("--json", default=None)
    p.add_argument("--plots", default=None)
    p.add_argument("--update", default=None, metavar="JSON",
                   help="an earlier result of the same experiment: its runs outside this grid are kept")
    main(p.parse_args())
