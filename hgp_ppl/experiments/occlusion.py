"""§5.3 rebuilt from mocap: occluded right arm and a lost knee, in 2D.

Train on the slow walk alone; test on 35_01 with no right-arm markers and the
right knee lost in the second half, with the truncated likelihood (no growth
beyond 30 cm).  The hierarchical search (back-off stops at the upper body,
where the right arm is unobserved) against full back-off (the "flat"
part-based search).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..kinematics import MARKER_NAMES
from ..observation import Orthographic2D
from .protocol import (
    CAMERA,
    OCCLUSION,
    RIGHT_ARM,
    TRUNCATE_MM,
    marker_mask,
    protocol_with_test,
    trained_models,
)
from .report import monocular_plots
from .runner import ERRORS, StageTimes, run_over_training_seeds


def occlusion(*, data_dir=None, test=None, seeds: int = 5, particles: int = 100,
              layers: int = 10, noise_mm: float = 10.0, plots_dir=None, progress=True, use_cache=True,
              fit_config=None, gpdm_config=None, training_seeds: int = 1) -> dict:
    """§5.3 analogue: occluded right arm, right knee lost in the second half;
    returns the JSON-ready result.

    ``test``: the test frames as a trial spec (text or a parsed ``(name, frames)``
    pair; default the protocol's)."""
    protocol, trial = protocol_with_test(OCCLUSION, test, seeds=seeds, particles=particles, layers=layers,
                                         data_dir=data_dir)
    times = StageTimes()
    first = trained_models(protocol, data_dir=data_dir, progress=progress, use_cache=use_cache, times=times,
                           fit_config=fit_config, gpdm_config=gpdm_config)
    hg, _, _, cached = first
    n = len(trial)
    masks = np.tile(marker_mask(missing=RIGHT_ARM), (n, 1))
    lost = np.arange(n) >= n // 2
    knee = MARKER_NAMES.index("rknee")
    masks[lost, knee] = 0.0
    cam = Orthographic2D(sigma_mm=noise_mm, truncate_mm=TRUNCATE_MM)
    seed_list = list(range(seeds))
    runs, methods = run_over_training_seeds(
        protocol, lambda m: {"hgplvm_apf": (m.hgplvm, cam, None),
                             "hgplvm_apf_flat": (m.hgplvm, cam, {"respect_missing": False})},
        trial, masks, seed_list, particles, layers, progress, times, training_seeds=training_seeds, first=first,
        noise_mm=noise_mm, data_dir=data_dir, use_cache=use_cache, fit_config=fit_config, gpdm_config=gpdm_config)
    knee_err = {}
    for m, rs in runs.items():
        per_seed = []
        for r in rs:
            em = _expected_markers(hg, r)
            per_seed.append(float(np.linalg.norm(em[lost, knee] - r.truth_markers[lost, knee], axis=-1).mean()))
        knee_err[m] = round(float(np.mean(per_seed)), 1)
    result = {
        "protocol": {**dataclasses.asdict(protocol), "right_knee_lost_from_frame": int(trial.frame_numbers[n // 2]),
                     "truncate_mm": TRUNCATE_MM, "noise_mm": noise_mm, "camera": CAMERA,
                     "training_seeds": training_seeds, "models_from_cache": cached},
        "methods": methods,
        "highlights": {
            "occluded right arm 3D error, optimistic / weighted / expected (mm)": {
                m: [round(methods[m]["parts"]["right_arm"][k], 1) for k in ERRORS] for m in methods},
            "right knee 3D error where it is lost, expected pose (mm)": knee_err,
        },
        "stage_seconds": times.seconds,
    }
    if plots_dir is not None:
        result["plots"] = monocular_plots(plots_dir, "occlusion", hg.skeleton, hg.layout, trial, runs)
    return result


def _expected_markers(model, r) -> np.ndarray:
    """The 15 markers (F, 15, 3) of each frame's expected pose."""
    return np.asarray(model.markers_batch(r.expected_pose))
