"""The multi-seed runner every experiment shares.

:func:`run_methods` runs each method (a model, its observation model and
sampler options) over every seed on one test trial with the APF, compiling
once per method; :func:`summarise` averages a method's runs into the JSON the
experiments report.  :func:`run_over_training_seeds` repeats that for models
trained from several training seeds (the initialisation jitter), so a result's
spread covers training as well as search: 300 L-BFGS iterations of an objective
that does not converge amplify tiny differences, between seeds as between CPUs.

Each method's summary carries ``timings`` (wall seconds, summed over training
seeds and seeds): ``train_seconds`` (training its model, compilation included,
or, with ``from_cache``, loading it), ``compile_seconds`` (building the sampler
and compiling its search) and ``search_seconds`` (the search, after compilation).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from ..estimate import Estimate, estimate, prepare

#: The three error measures, in the order tables show them.
ERRORS = ("optimistic_error_mm", "weighted_error_mm", "expected_error_mm")


@dataclass
class StageTimes:
    """Wall seconds per named stage, summed over repeats."""

    seconds: dict = field(default_factory=dict)

    def add(self, name, start):
        """Add the wall seconds since ``start`` (a :func:`time.perf_counter` value) to stage ``name``."""
        self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - start


def run_methods(methods: dict, trial, masks, seeds, particles, layers, progress, times, noise_mm=None,
                setup_seconds: dict | None = None, context: str = "") -> dict:
    """Each method — ``label: (model, observation model or kind, sampler options)`` —
    over every seed on ``trial``, compiling its APF once; ``{label: [Estimate per seed]}``.
    ``setup_seconds``, if given, gets each label's seconds building its sampler.
    Each search's progress is labelled ``search LABEL seed k/K`` and ``context``
    (e.g. ``", training seed 2/3"``)."""
    runs = {}
    for label, (model, obs_model, options) in methods.items():
        start = time.perf_counter()
        prepared = prepare(model, "apf", particles=particles, layers=layers, observation=obs_model,
                           options=options)
        if setup_seconds is not None:
            setup_seconds[label] = setup_seconds.get(label, 0.0) + time.perf_counter() - start
        runs[label] = []
        for k, s in enumerate(seeds):
            start = time.perf_counter()
            stage = f"search {label} seed {k + 1}/{len(seeds)}{context}" if progress else False
            runs[label].append(estimate(model, trial, seed=s, masks=masks, noise_mm=noise_mm, progress=stage,
                                        prepared=prepared))
            times.add(f"{label}: compile + search", start)
        times.seconds[f"{label}: search (per seed, after compilation)"] = float(
            np.mean([r.seconds for r in runs[label]]))
    return runs


def summarise(runs: list[Estimate], seeds: list[int], training_seeds: int = 1) -> dict:
    """Per-method JSON: the ``estimate`` shape averaged over all runs (training
    seed by APF seed, in that order), plus ``*_sd`` (over all runs),
    ``*_per_seed`` (every run), ``*_per_training_seed`` (each training seed's
    mean over APF seeds) and ``*_sd_training`` (the spread of those means)."""
    if len(runs) != training_seeds * len(seeds):
        raise ValueError(f"{len(runs)} runs for {training_seeds} training seeds × {len(seeds)} seeds")
    out = runs[0].to_json()
    for key in ERRORS:
        means = [float(np.mean(getattr(r, key))) for r in runs]
        out[key] = float(np.mean(means))
        out[f"{key}_sd"] = float(np.std(means, ddof=1)) if len(means) > 1 else 0.0
        out[f"{key}_per_seed"] = means
        by_training = np.reshape(means, (training_seeds, len(seeds))).mean(1)
        out[f"{key}_per_training_seed"] = by_training.tolist()
        out[f"{key}_sd_training"] = float(np.std(by_training, ddof=1)) if training_seeds > 1 else 0.0
        out["per_frame"][key] = np.mean([getattr(r, key) for r in runs], axis=0).tolist()
    for part in out.get("parts", {}):
        for key in ERRORS:
            means = [float(np.mean(r.parts[part][key])) for r in runs]
            out["parts"][part][key] = float(np.mean(means))
            out["parts"][part][f"{key}_sd"] = float(np.std(means, ddof=1)) if len(means) > 1 else 0.0
    if "reprojection_error_mm" in out:
        for key in ERRORS:
            out["reprojection_error_mm"][key] = float(np.mean([np.mean(r.reprojection[key]) for r in runs]))
    out["seeds"] = list(seeds)
    out["training_seeds"] = list(range(training_seeds))
    out["logdensity_evaluations"] = int(np.mean([r.logdensity_evaluations for r in runs]))
    out["seconds"] = float(np.mean([r.seconds for r in runs]))
    out["compile_seconds"] = float(runs[0].compile_seconds)
    return out


def run_over_training_seeds(protocol, methods_for, trial, masks, seeds, particles, layers, progress, times, *,
                            training_seeds: int = 1, first=None, noise_mm=None, data_dir=None, use_cache=True,
                            fit_config=None, gpdm_config=None) -> tuple[dict, dict]:
    """:func:`run_methods` for the models of each training seed t = 0..K−1 (the
    training configurations' seeds plus t), pooled: ``(runs, summaries)``.

    ``methods_for(models)`` gives the methods for one :class:`TrainedModels`;
    ``first``: the models of training seed 0 if the caller has them already."""
    from ..gpdm import GPDMConfig
    from ..training import FitConfig
    from .protocol import trained_models

    if training_seeds < 1:
        raise ValueError(f"training_seeds must be at least 1, got {training_seeds}")
    fit_config, gpdm_config = fit_config or FitConfig(), gpdm_config or GPDMConfig()
    runs: dict = {}
    timings: dict = {}
    for t in range(training_seeds):
        if t == 0 and first is not None:
            models = first
        else:
            models = trained_models(protocol, data_dir=data_dir, progress=progress, use_cache=use_cache,
                                    times=times, fit_config=replace(fit_config, seed=fit_config.seed + t),
                                    gpdm_config=replace(gpdm_config, seed=gpdm_config.seed + t))
        methods, setup = methods_for(models), {}
        if progress and t == 0:
            _overall(methods, seeds, training_seeds)
        context = f", training seed {t + 1}/{training_seeds}" if training_seeds > 1 else ""
        for label, rs in run_methods(methods, trial, masks, seeds, particles, layers, progress, times,
                                     noise_mm, setup_seconds=setup, context=context).items():
            runs.setdefault(label, []).extend(rs)
            _add_timings(timings.setdefault(label, _no_timings()), models, methods[label][0], setup[label], rs)
    summaries = {m: summarise(rs, seeds, training_seeds) for m, rs in runs.items()}
    for m, summary in summaries.items():
        summary["timings"] = timings[m]
    return runs, summaries


def _overall(methods: dict, seeds, training_seeds: int) -> None:
    """The overall line of a multi-stage run, on stderr: what is still to come."""
    import sys

    searches = len(methods) * len(seeds) * training_seeds
    trainings = 2 * (training_seeds - 1)
    what = f"{searches} searches ({len(methods)} methods × {len(seeds)} seeds"
    what += f" × {training_seeds} training seeds)" if training_seeds > 1 else ")"
    if trainings:
        what += f" and {trainings} more trainings (H-GPLVM and GPDM for training seeds 2 to {training_seeds})"
    print(f"to do: {what}: {', '.join(methods)}", file=sys.stderr, flush=True)


def _no_timings() -> dict:
    return {"train_seconds": 0.0, "from_cache": True, "compile_seconds": 0.0, "search_seconds": 0.0}


def _add_timings(into: dict, models, model, setup: float, runs: list[Estimate]) -> None:
    """Add one training seed's times of a method (its ``model``, one of ``models``)."""
    role = next((r for r in ("hgplvm", "gpdm") if getattr(models, r, None) is model), None)
    into["train_seconds"] += float(getattr(models, "seconds", {}).get(role, 0.0))
    into["from_cache"] = bool(into["from_cache"] and getattr(models, "from_cache", False))
    into["compile_seconds"] += setup + float(sum(r.compile_seconds for r in runs))
    into["search_seconds"] += float(sum(r.seconds for r in runs))
