"""3D poses from 2D keypoints seen through a known pinhole camera, root and heading unknown.

:func:`estimate_keypoints` runs a sampler (the APF by default) on every frame
of a :class:`~hgp_ppl.keypoints.Keypoints` file with the
:class:`~hgp_ppl.observation.Perspective` observation model: the pose, the
root's position (on the ground plane and its height, relative to an anchor
read off the keypoints) and the heading about the world's up axis are all
searched.  The result, a :class:`KeypointEstimate`, holds per frame the
expected pose, the expected root position and the circular mean of the
particles' headings, and the 15 markers placed in the camera file's world
frame (``positions_mm``); with a ground-truth trial, MPJPE and PA-MPJPE in
the world and the paper's zero-root errors.  :meth:`KeypointEstimate.to_json`
is the ``hgp-ppl estimate --keypoints ... --json`` shape and
:meth:`KeypointEstimate.write_bvh` writes the motion as BVH
(docs/from-keypoints.md).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from .errors import DataError
from .kinematics import MARKER_NAMES
from .observation import Perspective, _rot_y, observe

FREE = ("root_x", "root_y", "root_z", "heading")


@dataclass
class KeypointEstimate:
    sampler: str
    frames: list[int]  # the keypoint file's frame numbers (image ids)
    positions_mm: np.ndarray  # (F, 15, 3) world (camera file's frame), mm
    root_positions_mm: np.ndarray  # (F, 3) the expected root (pelvis) position
    headings: np.ndarray  # (F,) radians about +y: circular mean of the particles'
    expected_pose: np.ndarray = field(repr=False)  # (F, 50)
    weights: np.ndarray = field(repr=False)  # (F, N) normalised
    particles: dict = field(repr=False)  # position PyTree (F, N, ...)
    reprojection_px: np.ndarray = field(repr=False)  # (F,) expected hypothesis vs observed keypoints
    logdensity_evaluations: int = 0
    seconds: float = 0.0
    compile_seconds: float = 0.0
    refine: str = "none"
    observation_model: Perspective | None = field(repr=False, default=None)
    model: object = field(repr=False, default=None)
    mpjpe_mm: np.ndarray | None = field(repr=False, default=None)  # (F,) with truth
    pa_mpjpe_mm: np.ndarray | None = field(repr=False, default=None)
    zero_root: dict = field(default_factory=dict)  # optimistic/weighted/expected_error_mm (F,) each, with truth
    truth_positions_mm: np.ndarray | None = field(repr=False, default=None)  # (F, 15, 3) with root

    def to_json(self) -> dict:
        out = {
            "sampler": self.sampler,
            "frames": [int(f) for f in self.frames],
            "marker_names": list(MARKER_NAMES),
            "positions_mm": np.round(np.asarray(self.positions_mm, np.float64), 3).tolist(),
            "root_positions_mm": np.round(np.asarray(self.root_positions_mm, np.float64), 3).tolist(),
            "headings_rad": [float(h) for h in self.headings],
            "mpjpe_mm": None if self.mpjpe_mm is None else float(np.mean(self.mpjpe_mm)),
            "pa_mpjpe_mm": None if self.pa_mpjpe_mm is None else float(np.mean(self.pa_mpjpe_mm)),
            "reprojection_px": float(np.mean(self.reprojection_px)),
            "logdensity_evaluations": int(self.logdensity_evaluations),
            "seconds": float(self.seconds),
            "compile_seconds": float(self.compile_seconds),
            "refine": self.refine,
        }
        if self.zero_root:
            out.update({k: float(np.mean(v)) for k, v in self.zero_root.items()})
        if self.mpjpe_mm is not None:
            out["per_frame"] = {"mpjpe_mm": [float(v) for v in self.mpjpe_mm],
                                "pa_mpjpe_mm": [float(v) for v in self.pa_mpjpe_mm]}
        return out

    def write_bvh(self, path: str | os.PathLike, fps: float, **kwargs):
        """The expected poses at the expected root positions and headings, as a
        BVH file (:func:`hgp_ppl.bvh_writer.write_bvh_poses`): its root joint
        is at ``root_positions_mm``, the JSON's pelvis."""
        from .bvh_writer import write_bvh_poses

        return write_bvh_poses(path, self.model, np.asarray(self.expected_pose, np.float64),
                               root_positions_mm=np.asarray(self.root_positions_mm, np.float64),
                               headings=np.asarray(self.headings, np.float64), fps=fps, **kwargs)


def truth_world_markers(trial) -> np.ndarray:
    """The 15 markers (F, 15, 3) mm of a :class:`~hgp_ppl.data.Trial` as recorded
    (root translation and rotation included, like ``hgp-ppl markers``)."""
    from . import kinematics

    kin = kinematics.build_markers(trial.skeleton)
    fn = jax.jit(jax.vmap(kinematics.markers, in_axes=(None, 0, 0)))
    return np.asarray(fn(kin, np.asarray(trial.channels), np.asarray(trial.root)), np.float64)


@jax.jit
def _place(markers, root, heading):
    """Zero-root markers (F, 15, 3) turned by heading (F,) and put at root (F, 3)."""
    m = markers - markers[:, :1, :]
    return jnp.einsum("fij,fmj->fmi", _rot_y(heading), m) + root[:, None, :]


def _summaries(obs_model, em, particles, w, obs):
    """Per frame: expected root (F, 3), circular-mean heading (F,), the
    expected hypothesis' pixels (F, 15, 2)."""
    free = {k: jnp.asarray(particles[k]) for k in FREE}
    wj = jnp.asarray(w, em.dtype)
    anchors = jax.vmap(obs_model.anchor)(obs)  # (F, 3)
    offsets = jnp.stack([jnp.sum(wj * free[k], 1) for k in ("root_x", "root_y", "root_z")], -1)
    root = anchors + offsets
    h = free["heading"]
    heading = jnp.arctan2(jnp.sum(wj * jnp.sin(h), 1), jnp.sum(wj * jnp.cos(h), 1))
    world = _place(jnp.asarray(em), root, heading)
    uv = jax.vmap(obs_model.render)(world)
    return np.asarray(root, np.float64), np.asarray(heading, np.float64), np.asarray(uv, np.float64)


def _truth_rows(truth, frames):
    numbers = [int(n) for n in truth.frame_numbers]
    where = {n: i for i, n in enumerate(numbers)}
    missing = [f for f in frames if f not in where]
    if missing:
        raise DataError(f"truth trial {truth.name} has no frame {missing[0]} of the keypoints "
                        f"({len(missing)} of {len(frames)} keypoint frames are not in it)")
    return np.asarray([where[f] for f in frames])


def estimate_keypoints(model, keypoints, camera, *, sampler: str = "apf", particles: int | None = None,
                       layers: int | None = None, seed: int = 0, refine: str = "none",
                       sigma_px: float = 5.0, truncate_px: float | None = None, truth=None,
                       progress: bool = False, options: dict | None = None, refine_options: dict | None = None,
                       observation_options: dict | None = None, prepared=None) -> KeypointEstimate:
    """Estimate every frame of ``keypoints`` (:class:`~hgp_ppl.keypoints.Keypoints`)
    seen through ``camera`` (:class:`~hgp_ppl.camera.Camera`) with ``model``
    (an H-GPLVM or the GPDM baseline) and ``sampler``.

    The observation model is ``Perspective.for_camera(camera, keypoints.format,
    sigma_px=..., truncate_px=..., **observation_options)``.  ``particles`` ×
    ``layers``: the budget per frame (:func:`hgp_ppl.estimate.prepare`).
    ``seed`` keys the sampler per frame.  ``refine``: a final stage
    (:data:`hgp_ppl.refine.METHODS`; not for the GPDM).  ``truth``: a
    :class:`~hgp_ppl.data.Trial` holding every keypoint frame (by AMC frame
    number): then MPJPE and PA-MPJPE of ``positions_mm`` against its markers
    with root, and the zero-root errors of the paper.  ``prepared``: a
    ``(model, sampler)`` pair from :func:`hgp_ppl.estimate.prepare` with a
    Perspective observation model, reused (seeds, models)."""
    from .estimate import (
        REFINE_KEY,
        _refine_search,
        _search,
        _warn_unweighed,
        check_seed,
        prepare,
        refine_config,
    )
    from .metrics import three_errors_mm

    seed = check_seed(seed)
    refine_cfg = refine_config(refine, refine_options)
    if len(keypoints) == 0:
        raise DataError("no keypoint frames to estimate from")
    mask = np.asarray(keypoints.mask, bool)
    if not mask.any(axis=1).all():
        empty = [int(f) for f, m in zip(keypoints.frames, mask) if not m.any()]
        raise DataError(f"no keypoint observed at frame(s) {', '.join(map(str, empty[:5]))}: nothing to estimate from")
    if prepared is None:
        obs_model = Perspective.for_camera(camera, keypoints.format, sigma_px=sigma_px, truncate_px=truncate_px,
                                           **(observation_options or {}))
        prepared = prepare(model, sampler, particles=particles, layers=layers, observation=obs_model,
                           options=options)
    bound, s = prepared
    obs_model = bound.observation_model
    if not isinstance(obs_model, Perspective):
        raise DataError("estimate_keypoints: the prepared model's observation model is not a Perspective")
    if refine_cfg.method != "none":
        from .refine import hgplvm_of

        hgplvm_of(bound, refine_cfg.method)
    dtype = jnp.result_type(float)
    points = jnp.asarray(np.where(mask[..., None], keypoints.points, np.nan), dtype)
    obs = jax.vmap(observe)(points, jnp.asarray(mask, dtype))
    key = jax.random.PRNGKey(seed)
    res, seconds, compile_seconds = _search(s, jax.random.split(key, len(keypoints)), obs, progress)
    _warn_unweighed(s.name, keypoints.frames, res)
    evaluations = int(np.sum(res.logdensity_evaluations))
    if refine_cfg.method != "none":
        keys = jax.random.split(jax.random.fold_in(key, REFINE_KEY), len(keypoints))
        res, extra, rs, _ = _refine_search(bound, res, keys, obs, refine_cfg, progress)
        evaluations += int(np.sum(extra))
        seconds += rs
    w = np.asarray(res.weights, np.float64)
    w = w / w.sum(1, keepdims=True)
    em = np.asarray(bound.markers_batch(res.expected_pose))
    root, heading, uv = _summaries(obs_model, em, res.particles, w, obs)
    positions = np.asarray(_place(jnp.asarray(em), jnp.asarray(root, em.dtype), jnp.asarray(heading, em.dtype)),
                           np.float64)
    diff = np.linalg.norm(np.where(mask[..., None], uv - np.nan_to_num(np.asarray(keypoints.points)), 0.0), axis=-1)
    reprojection = np.where(mask, diff, 0.0).sum(1) / mask.sum(1)
    out = KeypointEstimate(
        sampler=s.name, frames=[int(f) for f in keypoints.frames], positions_mm=positions,
        root_positions_mm=root, headings=heading, expected_pose=np.asarray(res.expected_pose),
        weights=w, particles={k: np.asarray(v) for k, v in res.particles.items()}, reprojection_px=reprojection,
        logdensity_evaluations=evaluations, seconds=seconds, compile_seconds=compile_seconds,
        refine=refine_cfg.method, observation_model=obs_model, model=bound)
    if truth is not None:
        from .metrics import mpjpe_mm, pa_mpjpe_mm

        rows = _truth_rows(truth, out.frames)
        world = truth_world_markers(truth)[rows]
        out.truth_positions_mm = world
        out.mpjpe_mm = mpjpe_mm(positions, world)
        out.pa_mpjpe_mm = pa_mpjpe_mm(positions, world)
        zero_truth = np.asarray(bound.markers_batch(jnp.asarray(truth.poses[rows], dtype)))
        pm = np.asarray(bound.markers_batch(res.poses))
        names = ("optimistic_error_mm", "weighted_error_mm", "expected_error_mm")
        out.zero_root = dict(zip(names, three_errors_mm(pm, w, em, zero_truth)))
    return out
