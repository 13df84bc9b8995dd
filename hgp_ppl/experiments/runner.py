"""The multi-seed runner every experiment shares.

:func:`run_methods` runs each method (a model, its observation model and
sampler options) over every seed on one test trial with the APF, compiling
once per method; :func:`summarise` averages a method's runs into the JSON the
experiments report.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..estimate import Estimate, estimate, prepare

#: The three error measures, in the order tables show them.
ERRORS = ("optimistic_error_mm", "weighted_error_mm", "expected_error_mm")


@dataclass
class StageTimes:
    """Wall seconds per named stage, summed over repeats."""

    seconds: dict = field(default_factory=dict)

    def add(self, name, start):
        self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - start


def run_methods(methods: dict, trial, masks, seeds, particles, layers, progress, times, noise_mm=None) -> dict:
    """Each method — ``label: (model, observation model or kind, sampler options)`` —
    over every seed on ``trial``, compiling its APF once; ``{label: [Estimate per seed]}``."""
    runs = {}
    for label, (model, obs_model, options) in methods.items():
        prepared = prepare(model, "apf", particles=particles, layers=layers, observation=obs_model,
                           options=options)
        runs[label] = []
        for s in seeds:
            start = time.perf_counter()
            runs[label].append(estimate(model, trial, seed=s, masks=masks, noise_mm=noise_mm, progress=progress,
                                        prepared=prepared))
            times.add(f"{label}: compile + search", start)
        times.seconds[f"{label}: search (per seed, after compilation)"] = float(
            np.mean([r.seconds for r in runs[label]]))
    return runs


def summarise(runs: list[Estimate], seeds: list[int]) -> dict:
    """Per-method JSON: the ``estimate`` shape averaged over seeds, plus ``*_sd``."""
    out = runs[0].to_json()
    for key in ERRORS:
        means = [float(np.mean(getattr(r, key))) for r in runs]
        out[key] = float(np.mean(means))
        out[f"{key}_sd"] = float(np.std(means, ddof=1)) if len(means) > 1 else 0.0
        out[f"{key}_per_seed"] = means
        out["per_frame"][key] = np.mean([getattr(r, key) for r in runs], axis=0).tolist()
    for part in out.get("parts", {}):
        for key in ERRORS:
            out["parts"][part][key] = float(np.mean([np.mean(r.parts[part][key]) for r in runs]))
    if "reprojection_error_mm" in out:
        for key in ERRORS:
            out["reprojection_error_mm"][key] = float(np.mean([np.mean(r.reprojection[key]) for r in runs]))
    out["seeds"] = list(seeds)
    out["logdensity_evaluations"] = int(np.mean([r.logdensity_evaluations for r in runs]))
    out["seconds"] = float(np.mean([r.seconds for r in runs]))
    out["compile_seconds"] = float(runs[0].compile_seconds)
    return out


def run_and_summarise(methods: dict, trial, masks, seeds, particles, layers, progress, times,
                      noise_mm=None) -> tuple[dict, dict]:
    """:func:`run_methods`, then :func:`summarise` each method: ``(runs, summaries)``."""
    runs = run_methods(methods, trial, masks, seeds, particles, layers, progress, times, noise_mm)
    return runs, {m: summarise(rs, seeds) for m, rs in runs.items()}
