"""§5.1, novel poses from 3D mocap.

Train an H-GPLVM and the GPDM baseline on the two training cycles, estimate
every test frame independently with the APF (100 particles, 10 layers,
α = 0.5, Σ = 0.25 I) over several seeds, and compare the optimistic, weighted
and expected-pose errors with the paper's.
"""

from __future__ import annotations

import dataclasses

from .protocol import NOVEL_POSE, PAPER_NOVEL_POSE, protocol_with_test, trained_models
from .report import novel_pose_plots, reference_errors
from .runner import StageTimes, run_over_training_seeds


def novel_pose(*, data_dir=None, test=None, seeds: int = 5, particles: int = 100,
               layers: int = 10, plots_dir=None, progress=True, use_cache=True, fit_config=None,
               gpdm_config=None, training_seeds: int = 1) -> dict:
    """§5.1: the whole reproduction; returns the JSON-ready result.

    ``test``: the test frames as a trial spec (text or a parsed ``(name, frames)``
    pair; default the protocol's)."""
    protocol, test_trial = protocol_with_test(NOVEL_POSE, test, seeds=seeds, particles=particles, layers=layers,
                                              data_dir=data_dir)
    times = StageTimes()
    first = trained_models(protocol, data_dir=data_dir, progress=progress, use_cache=use_cache, times=times,
                           fit_config=fit_config, gpdm_config=gpdm_config)
    hg, _, _, cached = first
    seed_list = list(range(seeds))
    runs, methods = run_over_training_seeds(
        protocol, lambda m: {"hgplvm_apf": (m.hgplvm, "3d", None), "gpdm_apf": (m.gpdm, "3d", None)},
        test_trial, None, seed_list, particles, layers, progress, times, training_seeds=training_seeds,
        first=first, data_dir=data_dir, use_cache=use_cache, fit_config=fit_config, gpdm_config=gpdm_config)
    refs = reference_errors(hg, test_trial)
    result = {
        "protocol": {**dataclasses.asdict(protocol), "apf": {"survival_rate": 0.5, "sigma": 0.25},
                     "training_seeds": training_seeds, "models_from_cache": cached},
        "methods": methods,
        "paper": PAPER_NOVEL_POSE,
        "references": refs,
        "stage_seconds": times.seconds,
    }
    if plots_dir is not None:
        result["plots"] = novel_pose_plots(plots_dir, hg, test_trial, runs)
    return result
