"""§5.2 and §5.3 from monocular 2D data, rebuilt from mocap so they get numbers.

The paper's video tracks are not available, so the test sequences are CMU
mocap rendered through an orthographic side-view camera (image plane (z, y)
of the CMU frame, mm, scale 1, zero root rotation, the root's true
translation along z) with 10 mm of Gaussian noise; the 3D ground truth is
then known.  The hypothesis' pelvis carries an extra particle parameter, its
horizontal image position (``pelvis_offset``), initialised from the observed
pelvis and dispersed at every layer.

- :func:`combined_pose` (§5.2, "walking whilst waving"): train on a slow walk
  and a stand-and-wave; test on 35_01 with its left arm replaced by the
  (earlier, hand-flapping) wave of 143_25, cycled, observing the paper's 9
  feature points.  H-GPLVM + APF against the GPDM baseline.
- :func:`occlusion` (§5.3, occluded right arm, lost knee): train on the slow
  walk alone; test on 35_01 with no right-arm markers and the right knee lost
  in the second half, with the truncated likelihood (no growth beyond 30 cm).
  The hierarchical search (back-off stops at the upper body, where the right
  arm is unobserved) against full back-off (the "flat" part-based search).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .data import load_trial, parse_trial_spec, splice
from .kinematics import MARKER_NAMES
from .metrics import BODY_PARTS
from .observation import Orthographic2D
from .pose import LEAF_BONES
from .reproduce import Protocol, StageTimes, run_methods, summarise, trained_models

#: The paper's 9 WSL feature points (§5.2): hands, feet, knees, head, right shoulder, pelvis.
NINE_POINTS = ("lwrist", "rwrist", "lfoot", "rfoot", "lknee", "rknee", "head", "rshoulder", "pelvis")
RIGHT_ARM = ("rshoulder", "relbow", "rwrist")

COMBINED_POSE = Protocol("combined-pose", ("08_11:133:313:4", "143_25:282:362:2"), "35_01:1:358:4",
                         observation="2d")
WAVE_DONOR = "143_25:202:263:2"  # the earlier, hand-flapping part of the wave: outside the training window
OCCLUSION = Protocol("occlusion", ("08_11:133:313:4",), "35_01:1:358:4", observation="2d",
                     missing=RIGHT_ARM)
TRUNCATE_MM = 300.0


def _mask(visible=None, missing=()):
    m = np.zeros(len(MARKER_NAMES)) if visible is not None else np.ones(len(MARKER_NAMES))
    for name in visible or ():
        m[MARKER_NAMES.index(name)] = 1.0
    for name in missing:
        m[MARKER_NAMES.index(name)] = 0.0
    return m


def _test_trial(spec, skeleton, data_dir):
    name, frames = parse_trial_spec(spec)
    return load_trial(name, frames, skeleton=skeleton, data_dir=data_dir)


def combined_pose(*, data_dir=None, test: str | None = None, seeds: int = 5, particles: int = 100,
                  layers: int = 10, noise_mm: float = 10.0, plots_dir=None, progress=True, use_cache=True,
                  fit_config=None, gpdm_config=None) -> dict:
    """§5.2 analogue: walking whilst waving, from 9 points in 2D."""
    protocol = dataclasses.replace(COMBINED_POSE, test=test or COMBINED_POSE.test, seeds=seeds,
                                   particles=particles, layers=layers)
    times = StageTimes()
    hg, gp, trials, cached = trained_models(protocol, data_dir=data_dir, progress=progress,
                                            use_cache=use_cache, times=times, fit_config=fit_config,
                                            gpdm_config=gpdm_config)
    skeleton = trials[0].skeleton
    walk = _test_trial(protocol.test, skeleton, data_dir)
    wave = _test_trial(WAVE_DONOR, skeleton, data_dir)
    trial = splice(walk, wave, LEAF_BONES["left_arm"], name=f"{walk.name} waving")
    masks = np.tile(_mask(visible=NINE_POINTS), (len(trial), 1))
    cam = Orthographic2D(sigma_mm=noise_mm)
    seed_list = list(range(seeds))
    runs = run_methods({"hgplvm_apf": (hg, cam, None), "gpdm_apf": (gp, cam, None)}, trial, masks, seed_list,
                particles, layers, progress, times, noise_mm)
    methods = {m: summarise(rs, seed_list) for m, rs in runs.items()}
    result = {
        "protocol": {**dataclasses.asdict(protocol), "wave_donor": WAVE_DONOR, "observed": list(NINE_POINTS),
                     "camera": "orthographic (z, y), zero root rotation, true z translation, scale 1",
                     "noise_mm": noise_mm, "models_from_cache": cached},
        "methods": methods,
        "highlights": {
            "waving (left) arm 3D error, optimistic / weighted / expected (mm)": {
                m: [round(methods[m]["parts"]["left_arm"][k], 1) for k in
                    ("optimistic_error_mm", "weighted_error_mm", "expected_error_mm")] for m in methods},
        },
        "stage_seconds": times.seconds,
    }
    if plots_dir is not None:
        result["plots"] = monocular_plots(plots_dir, "combined_pose", hg.skeleton, hg.layout, trial, runs)
    return result


def occlusion(*, data_dir=None, test: str | None = None, seeds: int = 5, particles: int = 100,
              layers: int = 10, noise_mm: float = 10.0, plots_dir=None, progress=True, use_cache=True,
              fit_config=None, gpdm_config=None) -> dict:
    """§5.3 analogue: occluded right arm, right knee lost in the second half."""
    protocol = dataclasses.replace(OCCLUSION, test=test or OCCLUSION.test, seeds=seeds, particles=particles,
                                   layers=layers)
    times = StageTimes()
    hg, _, trials, cached = trained_models(protocol, data_dir=data_dir, progress=progress,
                                           use_cache=use_cache, times=times, fit_config=fit_config,
                                           gpdm_config=gpdm_config)
    trial = _test_trial(protocol.test, trials[0].skeleton, data_dir)
    n = len(trial)
    masks = np.tile(_mask(missing=RIGHT_ARM), (n, 1))
    lost = np.arange(n) >= n // 2
    masks[lost, MARKER_NAMES.index("rknee")] = 0.0
    cam = Orthographic2D(sigma_mm=noise_mm, truncate_mm=TRUNCATE_MM)
    seed_list = list(range(seeds))
    runs = run_methods({"hgplvm_apf": (hg, cam, None), "hgplvm_apf_flat": (hg, cam, {"respect_missing": False})},
                trial, masks, seed_list, particles, layers, progress, times, noise_mm)
    methods = {m: summarise(rs, seed_list) for m, rs in runs.items()}
    knee = MARKER_NAMES.index("rknee")
    knee_err = {}
    for m, rs in runs.items():
        per_seed = []
        for r in rs:
            em = _expected_markers(hg, r)
            per_seed.append(float(np.linalg.norm(em[lost, knee] - r.truth_markers[lost, knee], axis=-1).mean()))
        knee_err[m] = round(float(np.mean(per_seed)), 1)
    result = {
        "protocol": {**dataclasses.asdict(protocol), "right_knee_lost_from_frame": int(trial.frame_numbers[n // 2]),
                     "truncate_mm": TRUNCATE_MM, "noise_mm": noise_mm,
                     "camera": "orthographic (z, y), zero root rotation, true z translation, scale 1",
                     "models_from_cache": cached},
        "methods": methods,
        "highlights": {
            "occluded right arm 3D error, optimistic / weighted / expected (mm)": {
                m: [round(methods[m]["parts"]["right_arm"][k], 1) for k in
                    ("optimistic_error_mm", "weighted_error_mm", "expected_error_mm")] for m in methods},
            "right knee 3D error where it is lost, expected pose (mm)": knee_err,
        },
        "stage_seconds": times.seconds,
    }
    if plots_dir is not None:
        result["plots"] = monocular_plots(plots_dir, "occlusion", hg.skeleton, hg.layout, trial, runs)
    return result


def _expected_markers(model, r):
    import jax
    import jax.numpy as jnp

    return np.asarray(jax.vmap(model.markers)(jnp.asarray(r.expected_pose)))


def monocular_plots(plots_dir, stem, skeleton, layout, trial, runs) -> list[str]:
    """The 2D observation with each method's projected expected pose over it,
    and the 3D expected poses from a second (frontal) viewpoint (Fig. 4(c))."""
    from . import plots

    out = plots.ensure_dir(plots_dir)
    frames = np.asarray(trial.frame_numbers)
    picks = np.linspace(0, len(frames) - 1, 5).round().astype(int)
    first = {m: rs[0] for m, rs in runs.items()}
    p1 = out / f"{stem}_2d_overlay.png"
    plots.plot_2d_overlay(p1, skeleton, layout, frames[picks], first, picks)
    p2 = out / f"{stem}_3d_second_view.png"
    rows = {"truth": np.asarray(trial.poses)[picks]}
    rows.update({m: r.expected_pose[picks] for m, r in first.items()})
    # azim 90: looking along the walking direction z, i.e. at right angles to the camera.
    plots.plot_stick_figures(p2, skeleton, layout, frames[picks], rows, view=(10.0, 90.0),
                             title="3D expected poses seen from the front (the camera looked from the side)")
    return [str(p1), str(p2)]


__all__ = ["BODY_PARTS", "NINE_POINTS", "RIGHT_ARM", "combined_pose", "occlusion"]
