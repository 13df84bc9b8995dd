"""Training the §5.1 H-GPLVM: hgp-ppl (jointly, compiled L-BFGS) against GPy (node by node).

Both train the tree of Fig. 1 (``cmu_tree``: six leaves, two inner nodes, one
root per activity: 10 GP-LVMs) on the §5.1 training frames (protocol
``NOVEL_POSE``: ``86_07:2052:2212:4`` and ``91_26:1288:1448:4``, 80 frames, on
skeleton 35), with the same leaf data (pose channels centred and scaled per
channel, as :func:`hgp_ppl.training.fit` prepares them) and the same cap on
L-BFGS iterations (default 300):

- hgp-ppl: ``fit`` — every latent space and kernel jointly (MAP), one
  compiled L-BFGS loop; its ``FitStats`` give the compilation and the fitting
  time apart;
- GPy: the layered approximation, bottom-up, one ``GPy.models.GPLVM`` per
  node: RBF + Bias + White kernel, PCA initialisation, each leaf on its leaf
  data, each inner node on its children's trained latents concatenated (and
  centred), each activity's root on that activity's rows; SciPy's L-BFGS-B on
  GPy's objective and gradient with ``maxiter`` = the cap (GPy's own
  ``optimize(max_iters=...)`` would cap function evaluations too).  Times are
  per node, summed; "fit" is the optimisation alone, "total" adds building the
  model (PCA initialisation).

GPy runs with OpenBLAS on one thread, as hgp-ppl's training does
(:func:`hgp_ppl.optimise.one_blas_thread`; on a small, busy machine
OpenBLAS's threads make both many times slower); ``--threaded-blas`` leaves
GPy OpenBLAS's default.  Timings on a shared machine are noisy: run it twice.

    pip install 'hgp-ppl[bench]'        # GPy
    python benchmarks/train_vs_gpy.py [--iterations 300] [--data-dir DIR]

Targets: hgp-ppl's fit <= 1 s at 300 iterations on 2 CPU cores, and >= 10x
faster than GPy.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import platform
import sys
import time

import numpy as np

from hgp_ppl.experiments.protocol import NOVEL_POSE
from hgp_ppl.hierarchy import cmu_tree
from hgp_ppl.optimise import one_blas_thread
from hgp_ppl.training import FitConfig, _leaf_data, fit, load_training_trials

TARGET_FIT_S = 1.0
TARGET_RATIO = 10.0


def train_hgp_ppl(trials, iterations: int):
    start = time.perf_counter()
    trained = fit(trials, config=FitConfig(iterations=iterations), progress=False)
    return trained, time.perf_counter() - start


def _gpy_node(GPy, Y, q: int, iterations: int):
    """One GPy GP-LVM on ``Y`` (centred here): (latents, iterations, fit s, total s)."""
    import scipy.optimize

    start = time.perf_counter()
    kernel = GPy.kern.RBF(q) + GPy.kern.Bias(q) + GPy.kern.White(q)
    m = GPy.models.GPLVM(Y - Y.mean(0), q, init="PCA", kernel=kernel)
    fit_start = time.perf_counter()
    res = scipy.optimize.minimize(m._objective_grads, m.optimizer_array.copy(), jac=True, method="L-BFGS-B",
                                  options={"maxiter": iterations})
    m.optimizer_array = res.x
    end = time.perf_counter()
    return np.asarray(m.X, dtype=np.float64), int(res.nit), end - fit_start, end - start


def train_gpy(GPy, trials, iterations: int):
    """The layered GPy hierarchy: per node (name, iterations, fit s, total s)."""
    tree = cmu_tree()
    poses = np.concatenate([t.poses for t in trials]).astype(np.float64)
    _, _, _, leaf_Y = _leaf_data(tree, trials[0].layout.channel_names, poses)
    rows, start = [], 0
    for t in trials:
        rows.append((t.name, start, start + len(t)))
        start += len(t)
    latents, report = {}, []
    for name in reversed(tree.names):  # bottom-up: children before parents
        if name == tree.root:
            continue
        Y = leaf_Y[name] if tree.is_leaf(name) else np.concatenate([latents[c] for c in tree.children(name)], 1)
        latents[name], nit, fit_s, total_s = _gpy_node(GPy, Y, tree.node(name).latent_dim, iterations)
        report.append((name, nit, fit_s, total_s))
    Yroot = np.concatenate([latents[c] for c in tree.children(tree.root)], axis=1)
    for activity, lo, hi in rows:
        _, nit, fit_s, total_s = _gpy_node(GPy, Yroot[lo:hi], tree.node(tree.root).latent_dim, iterations)
        report.append((f"root ({activity})", nit, fit_s, total_s))
    return report


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--iterations", type=int, default=300, help="L-BFGS iteration cap (default 300)")
    p.add_argument("--data-dir", help="CMU data folder (default: HGP_PPL_DATA_DIR)")
    p.add_argument("--threaded-blas", action="store_true", help="GPy with OpenBLAS's default thread count")
    args = p.parse_args(argv)

    print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, load average "
          f"{', '.join(f'{v:.1f}' for v in os.getloadavg())}")
    trials = load_training_trials(NOVEL_POSE.train, skeleton=NOVEL_POSE.skeleton, data_dir=args.data_dir)
    print(f"§5.1 training data: {', '.join(NOVEL_POSE.train)} ({sum(len(t) for t in trials)} frames); "
          f"cap {args.iterations} iterations\n")

    trained, wall = train_hgp_ppl(trials, args.iterations)
    s = trained.stats
    try:
        import GPy
    except Exception as err:  # noqa: BLE001 - any failure to import is reported the same way
        print(f"hgp-ppl: {s.iterations} iterations, compile {s.compile_seconds:.2f} s, fit {s.fit_seconds:.3f} s, "
              f"fit() {wall:.2f} s")
        print(f"\nGPy is not available ({type(err).__name__}: {err}); install it with "
              "pip install 'hgp-ppl[bench]' (or pip install GPy) to compare.", file=sys.stderr)
        return 1

    blas = contextlib.nullcontext() if args.threaded_blas else one_blas_thread()
    with blas:
        nodes = train_gpy(GPy, trials, args.iterations)
    print(f"{'GPy node':<18} {'iterations':>10} {'fit (s)':>9} {'total (s)':>10}")
    for name, nit, fit_s, total_s in nodes:
        print(f"{name:<18} {nit:>10} {fit_s:>9.3f} {total_s:>10.3f}")
    gpy_fit, gpy_total = sum(n[2] for n in nodes), sum(n[3] for n in nodes)

    print(f"\n{'method':<32} {'GP-LVMs':>7} {'compile (s)':>11} {'fit (s)':>8} {'total (s)':>9}")
    print(f"{'hgp-ppl (joint, compiled)':<32} {len(nodes):>7} {s.compile_seconds:>11.2f} {s.fit_seconds:>8.3f} "
          f"{wall:>9.2f}")
    print(f"{'GPy ' + ('(threaded BLAS)' if args.threaded_blas else '(one BLAS thread)'):<32} {len(nodes):>7} "
          f"{'-':>11} {gpy_fit:>8.3f} {gpy_total:>9.2f}")
    print(f"\nhgp-ppl: {s.iterations} joint iterations, final objective {s.objective:.6g}"
          f"{' (converged)' if s.converged else ''}; GPy: {sum(n[1] for n in nodes)} iterations over "
          f"{len(nodes)} nodes; GPy {GPy.__version__}")
    ratio_fit, ratio_total = gpy_fit / s.fit_seconds, gpy_total / wall
    print(f"speed-up over GPy: {ratio_fit:.1f}x fitting (target >= {TARGET_RATIO:.0f}x), "
          f"{ratio_total:.1f}x including hgp-ppl's compilation")
    print(f"hgp-ppl fit {s.fit_seconds:.3f} s (target <= {TARGET_FIT_S:.0f} s): "
          f"{'met' if s.fit_seconds <= TARGET_FIT_S else 'NOT met'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
