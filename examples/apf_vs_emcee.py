"""
Example: the APF and emcee on the same model and frame
======================================================

Trains (or loads) the H-GPLVM of §5.1, takes one frame of the test walk 35_01,
and searches it twice with the same budget of log-density evaluations: the
annealed particle filter with back-off, and emcee on the full latent position
(one ensemble per activity, started at prior draws).  Prints the three errors
of each (mm), the time, emcee's ESS and R-hat per activity from ArviZ, and
draws the ground truth beside each sampler's best particle::

    python examples/apf_vs_emcee.py --frame 101 --out apf_vs_emcee.png
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from hgp_ppl import load_trial
from hgp_ppl.metrics import marker_error_mm
from hgp_ppl.model import HGPLVM
from hgp_ppl.observation import observe
from hgp_ppl.training import FitConfig, fit, load_training_trials
from samplers import base
from samplers.diagnostics import evaluations, to_inference_data

TRAIN = ("86_07:2052:2212:4", "91_26:1288:1448:4")


def get_model(args) -> HGPLVM:
    if args.model:
        return HGPLVM.load(args.model)
    trials = load_training_trials(TRAIN, skeleton="35", data_dir=args.data_dir)
    return HGPLVM(fit(trials, config=FitConfig(iterations=args.iterations), progress=False), trials[0].skeleton)


def run_inference(model, observation, *, particles, layers, seed):
    """Both samplers at the same budget of particles × layers evaluations, as
    each sampler spends it (``budget_options``): the APF N·R; emcee walkers ×
    (steps + 1) per activity, its walkers starting at prior draws."""
    key = jax.random.PRNGKey(seed)
    out = {}
    for name in ("apf", "emcee"):
        options = base.budget_options(name, model, particles=particles, layers=layers)
        s = base.make(name, model, **options)
        s.run(key, observation)  # compile (APF) / warm up
        start = time.perf_counter()
        r = s.run(key, observation)
        jax.block_until_ready(r.poses)
        out[name] = (r, time.perf_counter() - start)
    return out


def main(args):
    model = get_model(args)
    test = load_trial("35_01", [args.frame], skeleton="35", data_dir=args.data_dir)
    truth = model.markers(jnp.asarray(test.poses[0]))
    results = run_inference(model, observe(truth), particles=args.particles, layers=args.layers, seed=args.seed)
    print(f"frame {args.frame} of 35_01; errors in mm")
    print(f"{'sampler':<8}{'evaluations':>12}{'optimistic':>12}{'weighted':>10}{'expected':>10}{'seconds':>9}")
    best = {}
    for name, (r, seconds) in results.items():
        pm = jax.vmap(model.markers)(r.poses)
        err = np.asarray(marker_error_mm(pm, truth[None]))
        w = np.asarray(r.weights)
        exp = float(marker_error_mm(model.markers(r.expected_pose), truth))
        print(f"{name:<8}{evaluations(r):>12}{err.min():>12.1f}{(w * err).sum():>10.1f}{exp:>10.1f}{seconds:>9.2f}")
        best[name] = np.asarray(r.poses[int(np.argmin(err))])
    import arviz as az

    # One activity's ensemble at a time: walkers of different roots explore
    # different spaces, and R-hat across them means nothing.
    for a, activity in enumerate(model.activities):
        idata = to_inference_data(results["emcee"][0], model=model, activity=a)
        ess = az.ess(idata, var_names=["root"]).root.values.ravel()
        rhat = az.rhat(idata, var_names=["root"]).root.values.ravel()
        print(f"emcee root latent, {activity}: ESS {np.round(ess, 1)}, R-hat {np.round(rhat, 2)}")
    print("(a budget this small is far from converged)")
    if args.out:
        from hgp_ppl.plots import plot_stick_figures

        rows = {"truth": test.poses[:1], "hgplvm_apf": best["apf"][None], "emcee": best["emcee"][None]}
        plot_stick_figures(args.out, model.skeleton, model.layout, [args.frame], rows,
                           title="best particle of each sampler")
        print(f"figure written to {args.out}")
    return results


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    p.add_argument("--frame", type=int, default=101, help="AMC frame of 35_01 (default 101)")
    p.add_argument("--particles", type=int, default=100)
    p.add_argument("--layers", type=int, default=10)
    p.add_argument("--iterations", type=int, default=FitConfig.iterations, help="training iterations")
    p.add_argument("--model", help="a saved model instead of training")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", help="PNG of the best particles")
    p.add_argument("--data-dir", default=None)
    main(p.parse_args())
