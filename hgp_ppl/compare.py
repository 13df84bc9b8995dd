"""Samplers side by side: every combination of sampler, backed-off depth,
refinement and budget on the same frames and seeds (``hgp-ppl compare``).

A *budget* is log-density evaluations per frame.  Each sampler spends it its
own way: the budget B is handed to every sampler as the APF's B / 10
particles × 10 layers (:func:`samplers.base.budget_options`: emcee and SMC
translate it into walkers × steps, or particles × stages; NUTS and MALA into
chains × steps under a cap on gradient evaluations), and what each actually
spent is reported (``logdensity_evaluations``: all frames, refinement
included).  A *backed-off depth* d > 0 runs the sampler on
``model.backed_off(d)`` (:mod:`hgp_ppl.backed_off`), where generic samplers
can recombine body parts; 0 is the model itself.  *Refinement*
(:mod:`hgp_ppl.refine`) runs after the search and its evaluations are added.

Every combination is compiled once and run over the seeds; the observations
of a seed are the same for every combination (the seed gives the noise and the
sampler's keys).  For the MCMC samplers (emcee, NUTS, MALA) each run also gets
ArviZ's R-hat and bulk ESS of the pose over its chains, worst over frames
and pose channels (:func:`mcmc_diagnostics`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import numpy as np

from .errors import DataError
from .estimate import estimate, prepare

#: What each run of the JSON holds, in this order.
RUN_FIELDS = ("sampler", "backed_off", "refine", "budget", "seed", "optimistic_error_mm", "weighted_error_mm",
              "expected_error_mm", "logdensity_evaluations", "seconds")

#: Samplers whose result is a set of Markov chains (diagnosed with R-hat and ESS).
MCMC_SAMPLERS = ("emcee", "nuts", "mala")

#: Layers of the APF a budget is split into (B / LAYERS particles).
LAYERS = 10


def budget_particles(budget: int) -> int:
    """The APF particles of a budget: B / 10, at least 2."""
    return max(2, int(budget) // LAYERS)


def mcmc_diagnostics(est) -> dict | None:
    """R-hat (max) and bulk ESS (min) over the chains of an MCMC search, worst
    over frames, activities and coordinates (``est.chains``, (F, chains,
    draws, D): the decoded pose for NUTS and MALA, the walkers' latent
    coordinates for emcee).  Chains of different activities sample different
    targets (the mixture's components), so each activity's chains are
    diagnosed apart; coordinates that never move (a pose channel the model
    holds fixed) are skipped.  None when there are no chains, or fewer than 2
    per activity or 4 draws."""
    chains = getattr(est, "chains", None)
    comps = getattr(est, "chain_components", None)
    if chains is None or comps is None:
        return None
    import warnings

    from samplers.diagnostics import _arviz

    az = _arviz()
    chains, comps = np.asarray(chains), np.asarray(comps)
    rhat, ess, sizes = [], [], set()
    for frame, frame_comps in zip(chains, comps):
        for a in np.unique(frame_comps):
            group = frame[frame_comps == a]  # (C_a, S, D)
            moving = np.ptp(group.reshape(-1, group.shape[-1]), axis=0) > 1e-9 * (1 + np.abs(group).max())
            if group.shape[0] < 2 or group.shape[1] < 4 or not moving.any():
                continue
            sizes.add(group.shape[:2])
            with warnings.catch_warnings():  # constant coordinates (RuntimeWarning), more chains than draws (UserWarning)
                warnings.simplefilter("ignore", RuntimeWarning)
                warnings.simplefilter("ignore", UserWarning)
                ds = az.convert_to_dataset({"x": group[..., moving]})
                rhat.append(float(np.nanmax(az.rhat(ds)["x"].values)))
                ess.append(float(np.nanmin(az.ess(ds, method="bulk")["x"].values)))
    if not rhat:
        return None
    (c, s), = sizes if len(sizes) == 1 else [max(sizes)]
    finite = lambda v: float(v) if np.isfinite(v) else None  # strict JSON: an infinite R-hat (a chain that never moved) is null
    return {"rhat_max": finite(np.max(rhat)), "ess_bulk_min": finite(np.min(ess)),
            "chains_per_activity": int(c), "draws": int(s)}


def check_grid(model, samplers: Sequence[str], budgets: Sequence[int], seeds: int, backed_off: Sequence[int],
               refine: Sequence[str]) -> None:
    """DataError naming the first bad entry of the grid, before anything runs."""
    from samplers import base

    from .backed_off import check_depth

    if not samplers:
        raise DataError("--samplers: expected at least one sampler")
    for s in samplers:
        if s not in base.available():
            raise DataError(f"unknown sampler {s!r}; available: {', '.join(base.available())}")
    for b in budgets:
        if int(b) < 2 * LAYERS:
            raise DataError(f"budget {b}: expected at least {2 * LAYERS} evaluations per frame "
                            f"(the APF's 2 particles × {LAYERS} layers)")
    if seeds < 1:
        raise DataError(f"--seeds must be at least 1, got {seeds}")
    for d in backed_off:
        if d and not hasattr(model, "backed_off"):
            raise DataError(f"backed-off depth {d}: this model has no tree to cut (only an H-GPLVM does)")
        if hasattr(model, "backed_off"):
            try:
                check_depth(model, d)
            except ValueError as err:
                raise DataError(str(err)) from None
    from .refine import METHODS

    for r in refine:
        if r not in METHODS:
            raise DataError(f"refinement {r!r}: expected one of {', '.join(METHODS)}")


def compare(model, trial, *, samplers: Sequence[str], budgets: Sequence[int], seeds: int = 1,
            backed_off: Sequence[int] = (0,), refine: Sequence[str] = ("none",), observation: str = "3d",
            missing=(), masks=None, noise_mm: float | None = None, progress: bool = True,
            on_run: Callable[[dict], None] | None = None, test: str | None = None) -> dict:
    """Every combination on ``trial`` (``test``: its spec, for the JSON); the
    ``hgp-ppl compare --json`` dict.  ``observation``, ``missing``, ``masks``
    and ``noise_mm`` make the observations as :func:`hgp_ppl.estimate.estimate` does.

    ``on_run(run)`` is called as each run finishes (the CLI prints a row)."""
    check_grid(model, samplers, budgets, seeds, backed_off, refine)
    runs = []
    total, done = len(backed_off) * len(samplers) * len(budgets) * len(refine) * seeds, 0
    for depth in backed_off:
        target = model.backed_off(depth) if depth else model
        for sampler in samplers:
            for budget in budgets:
                try:
                    prepared = prepare(target, sampler, particles=budget_particles(budget), layers=LAYERS,
                                       observation=observation)
                except DataError as err:  # e.g. a budget a sampler cannot spend: say which combination
                    raise DataError(f"backed-off {depth}, budget {budget}: {err}") from None
                for method in refine:
                    for seed in range(seeds):
                        start = time.perf_counter()
                        done += 1
                        label = (f"[{done}/{total}] {sampler}, backed-off {depth}, budget {budget}"
                                 f"{'' if method == 'none' else ', refine ' + method}, seed {seed + 1}/{seeds}")
                        est = estimate(target, trial, seed=seed, missing=missing, masks=masks, noise_mm=noise_mm,
                                       progress=progress and label, prepared=prepared, refine=method)
                        run = {
                            "sampler": sampler, "backed_off": int(depth), "refine": method, "budget": int(budget),
                            "seed": seed,
                            "optimistic_error_mm": float(np.mean(est.optimistic_error_mm)),
                            "weighted_error_mm": float(np.mean(est.weighted_error_mm)),
                            "expected_error_mm": float(np.mean(est.expected_error_mm)),
                            "logdensity_evaluations": int(est.logdensity_evaluations),
                            "seconds": float(est.seconds + getattr(est, "refine_seconds", 0.0)),
                            "compile_seconds": float(est.compile_seconds),
                            "wall_seconds": time.perf_counter() - start,
                        }
                        if sampler in MCMC_SAMPLERS:
                            diag = mcmc_diagnostics(est)
                            if diag is not None:
                                run["diagnostics"] = diag
                        runs.append(run)
                        if on_run is not None:
                            on_run(run)
    return {"test": test, "frames": [int(f) for f in trial.frame_numbers],
            "observation": observation, "runs": runs}


def summary_rows(result: dict) -> list[dict]:
    """One row per combination (sampler, backed-off, refinement, budget):
    the errors' mean and sd over seeds, evaluations per frame."""
    groups: dict = {}
    frames = max(1, len(result.get("frames") or [1]))
    for r in result["runs"]:
        groups.setdefault((r["sampler"], r["backed_off"], r["refine"], r["budget"]), []).append(r)
    rows = []
    samplers = list(dict.fromkeys(r["sampler"] for r in result["runs"]))  # as first run
    refines = list(dict.fromkeys(r["refine"] for r in result["runs"]))
    order = lambda k: (k[1], samplers.index(k[0]), k[3], refines.index(k[2]))  # depth, sampler, budget, refine
    for (sampler, depth, method, budget), rs in sorted(groups.items(), key=lambda kv: order(kv[0])):
        row = {"sampler": sampler, "backed_off": depth, "refine": method, "budget": budget, "seeds": len(rs),
               "evaluations_per_frame": float(np.mean([r["logdensity_evaluations"] for r in rs])) / frames}
        for k in ("optimistic_error_mm", "weighted_error_mm", "expected_error_mm", "seconds"):
            v = np.asarray([r[k] for r in rs])
            row[k] = float(v.mean())
            row[k.replace("_mm", "") + "_sd"] = float(v.std(ddof=1)) if len(v) > 1 else 0.0
        diags = [r["diagnostics"] for r in rs if "diagnostics" in r]
        if diags:  # None: not finite (a chain that never moved)
            rh = [d["rhat_max"] for d in diags]
            row["rhat_max"] = float("inf") if None in rh else max(rh)
            row["ess_bulk_min"] = min(d["ess_bulk_min"] or 0.0 for d in diags)
        rows.append(row)
    return rows


def _cells(r: dict, missing: str) -> dict:
    """A summary row's errors as "mean ± sd", and R-hat and ESS (``missing`` where absent)."""
    out = {k: f"{r[k]:.1f} ± {r[k.replace('_mm', '') + '_sd']:.1f}"
           for k in ("optimistic_error_mm", "weighted_error_mm", "expected_error_mm")}
    out["rhat"] = f"{r['rhat_max']:.2f}" if "rhat_max" in r else missing
    out["ess"] = f"{r['ess_bulk_min']:.0f}" if "ess_bulk_min" in r else missing
    return out


def format_table(result: dict) -> str:
    """The summary as a plain-text table (errors in mm, mean ± sd over seeds)."""
    head = (f"{'sampler':<8}{'backed-off':>11}{'refine':>10}{'budget':>8}{'evals/frame':>12}"
            f"{'optimistic':>16}{'weighted':>16}{'expected':>16}{'R-hat':>7}{'ESS':>7}{'search s':>9}")
    lines = [head + "   (errors in mm: mean ± sd over seeds)"]
    for r in summary_rows(result):
        c = _cells(r, "-")
        lines.append(f"{r['sampler']:<8}{r['backed_off']:>11}{r['refine']:>10}{r['budget']:>8}"
                     f"{r['evaluations_per_frame']:>12.0f}{c['optimistic_error_mm']:>16}{c['weighted_error_mm']:>16}"
                     f"{c['expected_error_mm']:>16}{c['rhat']:>7}{c['ess']:>7}{r['seconds']:>9.2f}")
    return "\n".join(lines)


def plot_error_vs_evaluations(result: dict, path, *, error: str = "optimistic_error_mm") -> None:
    """Error (mean over frames; mean ± sd over seeds) against evaluations per
    frame, one line per sampler / backed-off depth / refinement: writes
    :func:`hgp_ppl.plots.error_vs_evaluations_figure` to ``path``."""
    from .plots import error_vs_evaluations_figure, save_figure

    save_figure(error_vs_evaluations_figure(result, error=error), path, dpi=110)


def markdown_table(result: dict) -> str:
    """The summary as a Markdown table (for the docs: generated from the JSON)."""
    head = ("| sampler | backed off | refine | budget | evaluations / frame | optimistic (mm) | weighted (mm) "
            "| expected (mm) | R-hat max | bulk ESS min |")
    lines = [head, "|" + "|".join(["---"] * 10) + "|"]
    for r in summary_rows(result):
        c = _cells(r, "–")
        lines.append(f"| {r['sampler']} | {r['backed_off']} | {r['refine']} | {r['budget']} | "
                     f"{r['evaluations_per_frame']:.0f} | {c['optimistic_error_mm']} | {c['weighted_error_mm']} | "
                     f"{c['expected_error_mm']} | {c['rhat']} | {c['ess']} |")
    return "\n".join(lines)


if __name__ == "__main__":  # python -m hgp_ppl.compare RESULT.json: the Markdown table of a compare run
    import json
    import sys

    for path in sys.argv[1:]:
        with open(path) as fh:
            print(markdown_table(json.load(fh)))
