"""§5.2 rebuilt from mocap: walking whilst waving, from 9 points in 2D.

Train on a slow walk and a stand-and-wave; test on 35_01 with its left arm
replaced by the (earlier, hand-flapping) wave of 143_25, cycled, observing
the paper's 9 feature points through the side-view camera of
:mod:`hgp_ppl.synthesis` with 10 mm of noise.  H-GPLVM + APF against the GPDM
baseline.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..data import load_trial, splice
from ..observation import Orthographic2D
from ..pose import LEAF_BONES
from .protocol import (
    CAMERA,
    COMBINED_POSE,
    NINE_POINTS,
    WAVE_DONOR,
    marker_mask,
    protocol_with_test,
    trained_models,
    trial_spec,
)
from .report import monocular_plots
from .runner import ERRORS, StageTimes, run_over_training_seeds


def combined_pose(*, data_dir=None, test=None, seeds: int = 5, particles: int = 100,
                  layers: int = 10, noise_mm: float = 10.0, plots_dir=None, progress=True, use_cache=True,
                  fit_config=None, gpdm_config=None, training_seeds: int = 1) -> dict:
    """§5.2 analogue: walking whilst waving, from 9 points in 2D; returns the JSON-ready result.

    ``test``: the walk as a trial spec (text or a parsed ``(name, frames)`` pair;
    default the protocol's)."""
    protocol, walk = protocol_with_test(COMBINED_POSE, test, seeds=seeds, particles=particles, layers=layers,
                                        data_dir=data_dir)
    times = StageTimes()
    donor = trial_spec(WAVE_DONOR)
    wave = load_trial(donor.name, donor.frames, skeleton=protocol.skeleton, data_dir=data_dir)
    trial = splice(walk, wave, LEAF_BONES["left_arm"], name=f"{walk.name} waving")
    first = trained_models(protocol, data_dir=data_dir, progress=progress, use_cache=use_cache, times=times,
                           fit_config=fit_config, gpdm_config=gpdm_config)
    hg, _, _, cached = first
    masks = np.tile(marker_mask(visible=NINE_POINTS), (len(trial), 1))
    cam = Orthographic2D(sigma_mm=noise_mm)
    seed_list = list(range(seeds))
    runs, methods = run_over_training_seeds(
        protocol, lambda m: {"hgplvm_apf": (m.hgplvm, cam, None), "gpdm_apf": (m.gpdm, cam, None)}, trial, masks,
        seed_list, particles, layers, progress, times, training_seeds=training_seeds, first=first,
        noise_mm=noise_mm, data_dir=data_dir, use_cache=use_cache, fit_config=fit_config, gpdm_config=gpdm_config)
    result = {
        "protocol": {**dataclasses.asdict(protocol), "wave_donor": WAVE_DONOR, "observed": list(NINE_POINTS),
                     "camera": CAMERA, "noise_mm": noise_mm, "training_seeds": training_seeds,
                     "models_from_cache": cached},
        "methods": methods,
        "highlights": {
            "waving (left) arm 3D error, optimistic / weighted / expected (mm)": {
                m: [round(methods[m]["parts"]["left_arm"][k], 1) for k in ERRORS] for m in methods},
        },
        "stage_seconds": times.seconds,
    }
    if plots_dir is not None:
        result["plots"] = monocular_plots(plots_dir, "combined_pose", hg.skeleton, hg.layout, trial, runs)
    return result
