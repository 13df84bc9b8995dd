"""H-GPLVM throughput: training time, and log-density evaluations per second.

Training: the two §5.1 cycles (``86_07:2052:2212:4`` and ``91_26:1288:1448:4``,
80 frames, two roots) with 1000 L-BFGS iterations (GPmat's count; the library's
default, ``FitConfig.iterations``, is 300).  A 1-iteration fit is timed first:
the set-up, the XLA compilation of the training loop (the first ``fit`` of
a structure compiles it; later fits of the same shapes in one process reuse it)
and one iteration, so "optimisation" is the full
fit minus that.  An earlier 1-iteration fit takes the one-time costs of the
first call (imports, helper compilations), reported on their own.

Evaluation: ``jax.jit(jax.vmap(f))`` over batches of random positions drawn
with ``model.sample`` (activities alternating), each with its activity, for
``f`` = ``logdensity``, the log-density of the position's own activity
(``model.component(a)``, what emcee and SMC evaluate; against one fixed 3D
observation), ``logdensity (mixture)`` (``model.logdensity``: the prior
marginalised over every activity), ``log_prior`` (given the activity) and
``log_likelihood`` (decode + kinematics + observation model).  Each timing is
the best of ``--repeats`` runs after a warm-up (compilation excluded), inputs
already on the device, default dtype (float32).  Batches larger than
``--chunk`` are also timed as ``jax.lax.map(logdensity, positions,
batch_size=CHUNK)`` (the same vmap, a chunk at a time).  A breakdown of
``logdensity`` into its parts follows, at the largest batch.

    python benchmarks/model_throughput.py [--sizes 1000 10000 100000] [--repeats 5]
    python benchmarks/model_throughput.py --model model.npz      # skip training

Targets: training <= 20 s and >= 200,000 logdensity evaluations/s on 2 CPU cores.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

from hgp_ppl.model import HGPLVM
from hgp_ppl.observation import observe
from hgp_ppl.training import FitConfig, fit, load_training_trials

TARGET_TRAIN_S = 20.0
TARGET_EVALS_PER_S = 200_000
TRAIN_SPECS = ["86_07:2052:2212:4", "91_26:1288:1448:4"]


def best_time(fn, args, repeats: int) -> float:
    """Best wall time (s) of ``fn(*args)`` over ``repeats`` runs, after one warm-up."""
    jax.block_until_ready(fn(*args))
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t0)
    return best


def time_training(specs, iterations: int, data_dir=None):
    """(trials, trained model, seconds of the first 1-iteration fit, of a second
    1-iteration fit, and of the full fit).  The first call also pays one-time
    costs (SciPy and tqdm imports, small helper compilations)."""
    trials = load_training_trials(specs, skeleton="35", data_dir=data_dir)
    times = []
    for n in (1, 1, iterations):
        t0 = time.perf_counter()
        trained = fit(trials, config=FitConfig(iterations=n), progress=False)
        times.append(time.perf_counter() - t0)
    return trials, trained, *times


def random_positions(model: HGPLVM, n: int, seed: int = 0):
    """``n`` prior draws (positions, a dict of node latents) and their activities (n,)."""
    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    activity = jnp.arange(n) % model.num_components
    return jax.jit(jax.vmap(model.sample))(keys, activity), activity


def parts(model: HGPLVM, obs):
    """The pieces of ``logdensity`` as functions of one position and its
    activity, of one pose or of one marker set (for the breakdown)."""
    tree = model.tree

    def gauss(x, mean, var):
        return -0.5 * jnp.sum((x - mean) ** 2 / var + jnp.log(var))

    def root_children(t, a):
        return sum(gauss(t[c], *model.conditional(c, t[tree.root], a)) for c in tree.children(tree.root))

    def inner_children(t, a):
        return sum(gauss(t[c], *model.conditional(c, t[p], a))
                   for p in tree.inner if p != tree.root for c in tree.children(p))

    return {
        "root prior (kernel density)": (lambda t, a: model.log_root_prior(t[tree.root], a), "position"),
        "root -> children (batched activity)": (root_children, "position"),
        "root -> children (activity fixed 0)": (lambda t, a: root_children(t, 0), "position"),
        "inner -> children": (inner_children, "position"),
        "decode (leaf means)": (lambda t, a: model.decode(t), "position"),
        "kinematics (pose -> 15 markers)": (model.markers, "pose"),
        "observation model (markers -> log lik)": (lambda m: model.observation_model.log_likelihood(m, obs),
                                                   "markers"),
    }


def main(args):
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}, {os.cpu_count()} CPU cores, "
          f"{platform.processor() or platform.machine()}; best of {args.repeats}")
    if args.model:
        model = HGPLVM.load(args.model)
        print(f"model {args.model}: activities {', '.join(model.activities)} (training not timed)")
    else:
        trials, trained, first, one, full = time_training(args.train, args.iterations, args.data_dir)
        model = HGPLVM(trained, trials[0].skeleton)
        n_it = len(trained.objective) - 1
        err = np.asarray(model.reconstruction_error_mm())
        print(f"\ntraining on {', '.join(args.train)} "
              f"({trained.poses.shape[0]} frames, {len(trials)} roots)\n")
        print(f"| {'stage':40} | {'seconds':>8} |")
        print(f"|{'-' * 42}|{'-' * 10}|")
        print(f"| {'first call only: imports, one-time costs':40} | {first - one:8.2f} |")
        print(f"| {'set-up + compile + 1 iteration':40} | {one:8.2f} |")
        print(f"| {f'optimisation ({n_it} iterations)':40} | {full - one:8.2f} |")
        print(f"| {'  per iteration (ms)':40} | {1e3 * (full - one) / max(n_it - 1, 1):8.2f} |")
        print(f"| {'full fit':40} | {full:8.2f} |")
        verdict = "meets" if full <= TARGET_TRAIN_S else "misses"
        print(f"\nfinal objective {trained.objective[-1]:.6g} after {n_it} iterations"
              f"{' (converged)' if trained.converged else ''}; reconstruction error "
              f"{err.mean():.2f} mm mean, {err.max():.2f} mm max; "
              f"full fit {full:.1f} s {verdict} the target of {TARGET_TRAIN_S:.0f} s")

    obs = observe(model.training_markers()[0])
    fns = {  # functions of (position, activity)
        "logdensity": lambda t, a: model.component(a).logdensity(t, obs),
        "logdensity (mixture)": lambda t, a: model.logdensity(t, obs),
        "log_prior": model.log_prior_given,
        "log_likelihood": lambda t, a: model.log_likelihood(t, obs),
    }
    rows = []
    for n in args.sizes:
        batch = random_positions(model, n)
        for name, f in fns.items():
            best = best_time(jax.jit(jax.vmap(f)), batch, args.repeats)
            rows.append((name, n, best, n / best))
        if args.chunk and n > args.chunk:  # the same vmap, applied chunk by chunk
            chunked = jax.jit(lambda t, a: jax.lax.map(lambda ta: fns["logdensity"](*ta), (t, a),
                                                       batch_size=args.chunk))
            best = best_time(chunked, batch, args.repeats)
            rows.append((f"logdensity, chunks {args.chunk}", n, best, n / best))
    print(f"\n| {'function':25} | {'batch':>7} | {'best ms':>9} | {'evals/s':>11} |")
    print(f"|{'-' * 27}|{'-' * 9}|{'-' * 11}|{'-' * 13}|")
    for name, n, best, rate in rows:
        print(f"| {name:25} | {n:>7,} | {best * 1e3:>9.2f} | {rate:>11,.0f} |")
    dens = [r for name, n, b, r in rows if name == "logdensity"]
    verdict = "meets" if max(dens) >= TARGET_EVALS_PER_S else "misses"
    print(f"\nlogdensity (one vmap): best {max(dens):,.0f}, worst {min(dens):,.0f} evals/s; "
          f"{verdict} the target of {TARGET_EVALS_PER_S:,}")
    chunked = [r for name, n, b, r in rows if name.startswith("logdensity, chunks")]
    if chunked:
        print(f"logdensity in chunks of {args.chunk}: worst {min(chunked):,.0f} evals/s")

    if args.no_breakdown:
        return rows
    n = max(args.sizes)
    batch = random_positions(model, n)
    poses = jax.jit(jax.vmap(model.decode))(batch[0])
    marks = jax.jit(jax.vmap(model.markers))(poses)
    inputs = {"position": batch, "pose": (poses,), "markers": (marks,)}
    print(f"\nlogdensity by part, batch {n:,} (each part jitted on its own)\n")
    print(f"| {'part':40} | {'best ms':>9} | {'evals/s':>11} |")
    print(f"|{'-' * 42}|{'-' * 11}|{'-' * 13}|")
    for name, (f, on) in parts(model, obs).items():
        best = best_time(jax.jit(jax.vmap(f)), inputs[on], args.repeats)
        print(f"| {name:40} | {best * 1e3:>9.2f} | {n / best:>11,.0f} |")
    return rows


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--train", action="append", default=None, metavar="TRIAL:START:STOP:STEP",
                   help="training activity, repeatable (default: the two §5.1 cycles)")
    p.add_argument("--iterations", type=int, default=1000, help="L-BFGS iterations (default 1000)")
    p.add_argument("--model", default=None, metavar="FILE", help="load this model instead of training")
    p.add_argument("--sizes", type=int, nargs="+", default=[1_000, 10_000, 100_000])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--chunk", type=int, default=1000,
                   help="also time logdensity as jax.lax.map(..., batch_size=CHUNK) on larger batches "
                   "(0: don't)")
    p.add_argument("--no-breakdown", action="store_true", help="skip the per-part timings")
    p.add_argument("--data-dir", default=None, help="CMU data folder (default $HGP_PPL_DATA_DIR)")
    return p


if __name__ == "__main__":
    args = build_parser().parse_args()
    args.train = args.train or TRAIN_SPECS
    main(args)
