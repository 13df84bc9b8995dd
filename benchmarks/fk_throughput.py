"""Forward-kinematics throughput: poses per second for the 15 SPEC markers.

``markers`` is jitted once per (batch size, dtype) and batched with
``jax.vmap``; each timing is the best of ``--repeats`` runs after a warm-up
(compilation excluded), inputs already on the device.  Poses are real 35_01
frames, tiled up to the batch size.  Rows cover the marker-pruned kinematics
(``build_markers``, 22 bones, what the model uses) and the full skeleton
(``build``, 30 bones), in float32 (JAX's default) and float64.

    python benchmarks/fk_throughput.py [--sizes 1000 10000 100000] [--repeats 5] [--with-root]

Target: >= 200,000 poses/s for the 15 markers on 2 CPU cores.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

from hgp_ppl import load_trial
from hgp_ppl.kinematics import build, build_markers, markers

TARGET_POSES_PER_S = 200_000


def time_batch(fn, kin, channels, root, repeats: int) -> float:
    """Best wall time (s) of ``fn`` over ``repeats`` runs, after one warm-up."""
    fn(kin, channels, root).block_until_ready()
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(kin, channels, root).block_until_ready()
        best = min(best, time.perf_counter() - t0)
    return best


def run(dtype: str, sizes, repeats: int, with_root: bool, data_dir=None):
    jax.config.update("jax_enable_x64", dtype == "float64")
    trial = load_trial("35_01", data_dir=data_dir)
    rows = []
    for label, kin in (("markers (22 bones)", build_markers(trial.skeleton)), ("full (30 bones)", build(trial.skeleton))):
        if with_root:
            fn = jax.jit(jax.vmap(markers, in_axes=(None, 0, 0)))
        else:
            fn = jax.jit(jax.vmap(lambda k, c, r: markers(k, c), in_axes=(None, 0, None)))
        for n in sizes:
            idx = np.arange(n) % len(trial)
            channels = jnp.asarray(trial.channels[idx], dtype=dtype)
            root = jnp.asarray(trial.root[idx], dtype=dtype) if with_root else jnp.zeros((), dtype)
            out_dtype = fn(kin, channels, root).dtype
            best = time_batch(fn, kin, channels, root, repeats)
            rows.append((str(out_dtype), label, n, best, n / best))
    return rows


def main(args):
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}, {os.cpu_count()} CPU cores, "
          f"{platform.processor() or platform.machine()}; best of {args.repeats}; "
          f"root {'as recorded' if args.with_root else 'None (zero)'}")
    rows = []
    for dtype in args.dtypes:
        rows += run(dtype, args.sizes, args.repeats, args.with_root, args.data_dir)
    print()
    print(f"| {'dtype':7} | {'kinematics':18} | {'batch':>7} | {'best ms':>9} | {'poses/s':>11} |")
    print(f"|{'-' * 9}|{'-' * 20}|{'-' * 9}|{'-' * 11}|{'-' * 13}|")
    for dtype, label, n, best, rate in rows:
        print(f"| {dtype:7} | {label:18} | {n:>7,} | {best * 1e3:>9.2f} | {rate:>11,.0f} |")
    pruned32 = [r for d, lab, n, b, r in rows if d == "float32" and lab.startswith("markers")]
    if pruned32:
        best = max(pruned32)
        verdict = "meets" if best >= TARGET_POSES_PER_S else "misses"
        print(f"\nfloat32 markers: best {best:,.0f} poses/s, {verdict} the target of {TARGET_POSES_PER_S:,}")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[1_000, 10_000, 100_000])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--dtypes", nargs="+", choices=("float32", "float64"), default=["float32", "float64"])
    p.add_argument("--with-root", action="store_true", help="apply each frame's recorded root transform")
    p.add_argument("--data-dir", default=None, help="CMU data folder (default $HGP_PPL_DATA_DIR)")
    return p


if __name__ == "__main__":
    main(build_parser().parse_args())
