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
the world and the paper's zero-root errors.  Without a camera the
:class:`~hgp_ppl.weak_perspective.WeakPerspective` model estimates a scale in
place of the depth.  By default a second, *tracked* pass follows
(:class:`TrackConfig`): each frame's root, heading (and scale) priors are
centred on a robust line fitted to the first pass' estimates over its
neighbours, so the person moves smoothly instead of jumping in depth from
frame to frame.  :meth:`KeypointEstimate.to_json`
is the ``hgp-ppl estimate --keypoints ... --json`` shape and
:meth:`KeypointEstimate.write_bvh` writes the motion as BVH
(docs/from-keypoints.md).
"""

from __future__ import annotations

import dataclasses
import os
import warnings
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from .errors import DataError
from .kinematics import MARKER_NAMES
from .observation import Perspective, anchored, observe, place_markers
from .weak_perspective import WeakPerspective

CAMERA_MODELS = (Perspective, WeakPerspective)


@dataclass(frozen=True)
class TrackConfig:
    """The tracked passes of :func:`estimate_keypoints`.

    After the first pass (every frame on its own, the wide priors), each of
    ``passes`` further passes centres every frame's priors on a robust
    straight-line fit (Theil–Sen, :func:`robust_line`) over the ``window``
    keypoint frames either side, against their frame numbers, of the previous
    pass' expected root position, heading (:func:`robust_heading_line`) and
    scale, with
    the tighter sds ``root_sd_mm`` (every root coordinate), ``heading_sd``
    (radians) and ``log_scale_sd`` (weak perspective).  ``passes = 0``:
    frames independent.  Each pass spends the sampler's budget again."""

    passes: int = 1
    window: int = 5
    root_sd_mm: float = 30.0
    heading_sd: float = 0.2
    log_scale_sd: float = 0.03

    def __post_init__(self):
        if not (isinstance(self.passes, int) and self.passes >= 0):
            raise ValueError(f"track passes must be an integer >= 0, got {self.passes!r}")
        if not (isinstance(self.window, int) and self.window >= 0):
            raise ValueError(f"track window must be an integer >= 0 (frames either side), got {self.window!r}")
        for name in ("root_sd_mm", "heading_sd", "log_scale_sd"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise ValueError(f"track {name} must be a positive number, got {v!r}")


def track_config(track) -> TrackConfig:
    """``track`` as a :class:`TrackConfig`: None or True (the defaults), False
    (no tracked pass), a dict of its fields, or one already; anything else or
    a bad field is a :class:`~hgp_ppl.errors.DataError`."""
    if track is None or track is True:
        return TrackConfig()
    if track is False:
        return TrackConfig(passes=0)
    if isinstance(track, TrackConfig):
        return track
    if isinstance(track, dict):
        known = {f.name for f in dataclasses.fields(TrackConfig)}
        unknown = sorted(set(track) - known)
        if unknown:
            raise DataError(f"track: unknown option(s) {', '.join(unknown)} (known: {', '.join(sorted(known))})")
        try:
            return TrackConfig(**track)
        except ValueError as err:
            raise DataError(str(err)) from None
    raise DataError(f"track must be True, False, None, a dict or a TrackConfig, got {type(track).__name__}")


def keypoint_observation_model(camera, format: str | None, *, sigma_px: float = 5.0,
                               truncate_px: float | None = None, **options):
    """The observation model for keypoints of ``format``: a
    :class:`~hgp_ppl.observation.Perspective` for ``camera``, or without one
    (None) a :class:`~hgp_ppl.weak_perspective.WeakPerspective` (``width`` and
    ``height`` in ``options`` put its origin at the image centre)."""
    if camera is None:
        return WeakPerspective.for_keypoints(format, sigma_px=sigma_px, truncate_px=truncate_px, **options)
    return Perspective.for_camera(camera, format, sigma_px=sigma_px, truncate_px=truncate_px, **options)


def tracked_observation_model(obs_model, cfg: TrackConfig):
    """``obs_model`` with the tracked pass' tight priors."""
    if isinstance(obs_model, Perspective):
        return dataclasses.replace(obs_model, root_sd_mm=cfg.root_sd_mm, height_sd_mm=cfg.root_sd_mm,
                                   heading_sd=cfg.heading_sd)
    return dataclasses.replace(obs_model, root_sd_mm=cfg.root_sd_mm, heading_sd=cfg.heading_sd,
                               log_scale_sd=cfg.log_scale_sd)


@dataclass
class KeypointPlan:
    """What :func:`prepare_keypoints` builds (and compiles) once, to reuse over
    seeds: ``first`` and (with tracked passes) ``tracked``, each a ``(model,
    sampler)`` pair of :func:`hgp_ppl.estimate.prepare`, and the track."""

    first: tuple
    tracked: tuple | None
    track: TrackConfig


def prepare_keypoints(model, obs_model, *, sampler: str = "apf", particles: int | None = None,
                      layers: int | None = None, options: dict | None = None, track=None) -> KeypointPlan:
    """The sampler built for ``obs_model`` (a Perspective or WeakPerspective),
    and for its tracked form when ``track`` (:func:`track_config`) asks for
    tracked passes."""
    from .estimate import prepare

    if not isinstance(obs_model, CAMERA_MODELS):
        raise DataError(f"keypoints need a Perspective or WeakPerspective observation model, "
                        f"got {type(obs_model).__name__}")
    cfg = track_config(track)
    first = prepare(model, sampler, particles=particles, layers=layers, observation=obs_model, options=options)
    tracked = None
    if cfg.passes:
        tracked = prepare(model, sampler, particles=particles, layers=layers,
                          observation=tracked_observation_model(obs_model, cfg), options=options)
    return KeypointPlan(first, tracked, cfg)


@dataclass
class KeypointEstimate:
    """3D poses estimated from a keypoint file's frames (docs/from-keypoints.md).

    ``sampler``: the sampler's name; ``frames``: the file's frame numbers (image
    ids); ``positions_mm`` (F, 15, 3): the markers in the world (the camera file's
    frame), mm; ``root_positions_mm`` (F, 3): the expected root (pelvis);
    ``headings`` (F,): radians about +y, the circular mean of the particles';
    ``expected_pose`` (F, 50); ``weights`` (F, N) normalised; ``particles``: the
    position PyTree (F, N, ...); ``reprojection_px`` (F,): the expected hypothesis
    against the observed keypoints; ``logdensity_evaluations``, ``seconds``,
    ``compile_seconds``, ``refine``: the search; ``observation_model``, ``model``:
    what searched.  With the truth: ``mpjpe_mm``, ``pa_mpjpe_mm`` (F,),
    ``zero_root`` (the three zero-root errors, (F,) each) and
    ``truth_positions_mm`` (F, 15, 3); ``projected_px``, ``observed_px``
    (F, 15, 2) and ``observed_mask`` (F, 15): the estimate's and the keypoints'
    pixels; ``tracked_passes``: the tracking passes run."""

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
    observation_model: Perspective | WeakPerspective | None = field(repr=False, default=None)
    model: object = field(repr=False, default=None)
    mpjpe_mm: np.ndarray | None = field(repr=False, default=None)  # (F,) with truth
    pa_mpjpe_mm: np.ndarray | None = field(repr=False, default=None)
    zero_root: dict = field(default_factory=dict)  # optimistic/weighted/expected_error_mm (F,) each, with truth
    truth_positions_mm: np.ndarray | None = field(repr=False, default=None)  # (F, 15, 3) with root
    projected_px: np.ndarray | None = field(repr=False, default=None)  # (F, 15, 2) the estimate's pixels
    tracked_passes: int = 0
    observed_px: np.ndarray | None = field(repr=False, default=None)  # (F, 15, 2) the keypoints' markers
    observed_mask: np.ndarray | None = field(repr=False, default=None)  # (F, 15)

    def to_json(self) -> dict:
        """A JSON summary: the positions (mm, rounded to 3 decimals), roots and
        headings per frame, the camera kind, the means over frames of the errors
        (``mpjpe_mm``, ``pa_mpjpe_mm``: None without the truth; ``reprojection_px``;
        the zero-root errors) and, with the truth, ``per_frame`` errors."""
        out = {
            "sampler": self.sampler,
            "frames": [int(f) for f in self.frames],
            "marker_names": list(MARKER_NAMES),
            "positions_mm": np.round(np.asarray(self.positions_mm, np.float64), 3).tolist(),
            "root_positions_mm": np.round(np.asarray(self.root_positions_mm, np.float64), 3).tolist(),
            "headings_rad": [float(h) for h in self.headings],
            "camera": "perspective" if isinstance(self.observation_model, Perspective) else "weak-perspective",
            "tracked_passes": int(self.tracked_passes),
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
        if self.pa_mpjpe_mm is not None:
            out["per_frame"] = {"pa_mpjpe_mm": [float(v) for v in self.pa_mpjpe_mm]}
            if self.mpjpe_mm is not None:
                out["per_frame"]["mpjpe_mm"] = [float(v) for v in self.mpjpe_mm]
        return out

    def write_bvh(self, path: str | os.PathLike, fps: float, **kwargs):
        """The expected poses at the expected root positions and headings, as a
        BVH file (:func:`hgp_ppl.bvh_writer.write_bvh_poses`): its root joint
        is at ``root_positions_mm``, the JSON's pelvis."""
        from .bvh_writer import write_bvh_poses

        return write_bvh_poses(path, self.model, np.asarray(self.expected_pose, np.float64),
                               root_positions_mm=np.asarray(self.root_positions_mm, np.float64),
                               headings=np.asarray(self.headings, np.float64), fps=fps, **kwargs)


    def figure_arguments(self, image_size=None) -> dict:
        """The keyword arguments of :mod:`hgp_ppl.keypoint_animation`'s
        functions for this estimate (the side view looks across the camera's
        optical axis; weak perspective's camera looks along −z)."""
        om = self.observation_model
        view = np.asarray(om.R, np.float64)[2] if isinstance(om, Perspective) else np.array([0.0, 0.0, -1.0])
        return {"frames": self.frames, "keypoints_px": self.observed_px, "keypoints_mask": self.observed_mask,
                "estimate_px": self.projected_px, "positions_mm": self.positions_mm, "view_axis": view,
                "image_size": image_size, "truth_mm": self.truth_positions_mm if self.mpjpe_mm is not None else None}

    def animate(self, path: str | os.PathLike, *, fps: float = 10.0, image_size=None, progress: bool = False) -> str:
        """An animated GIF: the keypoints with the projected estimate over them,
        and a side view (with the ground truth where it shares the world
        frame) (:func:`hgp_ppl.keypoint_animation.animate_keypoints`)."""
        from .keypoint_animation import animate_keypoints

        return animate_keypoints(path, fps=fps, progress=progress, **self.figure_arguments(image_size))


def truth_world_markers(trial) -> np.ndarray:
    """The 15 markers (F, 15, 3) mm of a :class:`~hgp_ppl.data.Trial` as recorded
    (root translation and rotation included, like ``hgp-ppl markers``)."""
    from . import kinematics

    kin = kinematics.build_markers(trial.skeleton)
    fn = jax.jit(jax.vmap(kinematics.markers, in_axes=(None, 0, 0)))
    return np.asarray(fn(kin, np.asarray(trial.channels), np.asarray(trial.root)), np.float64)


def robust_line(t, x, window: int):
    """Per row ``i``, a robust straight line through rows ``i − window … i +
    window`` of ``x`` (F, ...) against times ``t`` (F,), evaluated at
    ``t[i]``: Siegel's repeated median (the slope is the median over rows of
    each row's median slope to the others; then the median intercept).  A
    steady motion is followed exactly, at the ends of the sequence too (where
    a running median lags), and up to half a window's rows can be outliers
    without moving it."""
    t = np.asarray(t, np.float64)
    x = np.asarray(x, np.float64)
    flat = x.reshape(len(x), -1)
    out = np.empty_like(flat)
    for i in range(len(x)):
        lo, hi = max(0, i - window), min(len(x), i + window + 1)
        tw, xw = t[lo:hi], flat[lo:hi]
        dt = tw[None, :] - tw[:, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            slopes = np.where((dt != 0)[..., None], (xw[None, :] - xw[:, None]) / dt[..., None], np.nan)
        if len(tw) > 1 and np.isfinite(slopes).any():
            with warnings.catch_warnings():  # a row with no other time gives an all-NaN median: skipped
                warnings.simplefilter("ignore", RuntimeWarning)
                slope = np.nanmedian(np.nanmedian(slopes, 1), 0)
        else:
            slope = np.zeros(flat.shape[1])
        out[i] = np.median(xw - slope * (tw[:, None] - t[i]), 0)
    return out.reshape(x.shape)


def circular_median(h, window: int):
    """Per row, the angle of the window (as :func:`robust_line`'s) whose
    summed wrapped distance to the window's angles is least: a median on the
    circle, so a heading near ±π does not average to 0."""
    h = np.asarray(h, np.float64)
    out = np.empty_like(h)
    for i in range(len(h)):
        w = h[max(0, i - window):i + window + 1]
        d = np.abs(np.angle(np.exp(1j * (w[:, None] - w[None, :])))).sum(1)
        out[i] = w[np.argmin(d)]
    return out


def robust_heading_line(t, h, window: int):
    """:func:`robust_line` for angles: each window's angles are unwrapped about
    its :func:`circular_median` before the line is fitted, so a person
    turning through ±π is followed."""
    h = np.asarray(h, np.float64)
    centre = circular_median(h, window)
    out = np.empty_like(h)
    for i in range(len(h)):
        lo, hi = max(0, i - window), min(len(h), i + window + 1)
        d = np.angle(np.exp(1j * (h[lo:hi] - centre[i])))
        out[i] = centre[i] + robust_line(np.asarray(t, np.float64)[lo:hi], d, window)[i - lo]
    return np.angle(np.exp(1j * out))


_place = jax.jit(place_markers)


def _summaries(obs_model, em, particles, w, obs):
    """Per frame: the weighted mean root (F, 3), the circular weighted mean
    heading (F,), the weighted mean scale (F,; 1 for a pinhole camera), the
    expected hypothesis' pixels (F, 15, 2) and its world markers (F, 15, 3)."""
    free = {k: jnp.asarray(particles[k]) for k in obs_model.free_parameters}
    wj = jnp.asarray(w, em.dtype)

    def per_particle(fn):
        return jax.vmap(jax.vmap(fn, in_axes=(0, None)))(free, obs)

    root = jnp.sum(wj[..., None] * per_particle(obs_model.root_position), 1)
    h = per_particle(obs_model.heading)
    heading = jnp.arctan2(jnp.sum(wj * jnp.sin(h), 1), jnp.sum(wj * jnp.cos(h), 1))
    scale = jnp.sum(wj * per_particle(obs_model.scale), 1)
    world = _place(jnp.asarray(em), root, heading)
    uv = jax.vmap(obs_model.pixels)(world, scale)
    return tuple(np.asarray(x, np.float64) for x in (root, heading, scale, uv, world))


def _truth_rows(truth, frames):
    numbers = [int(n) for n in truth.frame_numbers]
    where = {n: i for i, n in enumerate(numbers)}
    missing = [f for f in frames if f not in where]
    if missing:
        raise DataError(f"truth trial {truth.name} has no frame {missing[0]} of the keypoints "
                        f"({len(missing)} of {len(frames)} keypoint frames are not in it)")
    return np.asarray([where[f] for f in frames])


def estimate_keypoints(model, keypoints, camera=None, *, sampler: str = "apf", particles: int | None = None,
                       layers: int | None = None, seed: int = 0, refine: str = "none",
                       sigma_px: float = 5.0, truncate_px: float | None = None, truth=None, track=None,
                       progress: bool = False, options: dict | None = None, refine_options: dict | None = None,
                       observation_options: dict | None = None, prepared: KeypointPlan | None = None
                       ) -> KeypointEstimate:
    """Estimate every frame of ``keypoints`` (:class:`~hgp_ppl.keypoints.Keypoints`)
    seen through ``camera`` (:class:`~hgp_ppl.camera.Camera`, or None: weak
    perspective) with ``model`` (an H-GPLVM or the GPDM baseline) and ``sampler``.

    The observation model is :func:`keypoint_observation_model` (``sigma_px``,
    ``truncate_px``, ``observation_options``).  ``particles`` × ``layers``: the
    budget per frame and per pass (:func:`hgp_ppl.estimate.prepare`).
    ``track``: the tracked passes (:func:`track_config`; default one pass,
    False: frames independent).  ``seed`` keys the sampler per frame and pass.
    ``refine``: a final stage (:data:`hgp_ppl.refine.METHODS`; not for the
    GPDM).  ``truth``: a :class:`~hgp_ppl.data.Trial` holding every keypoint
    frame (by AMC frame number): then the zero-root errors of the paper,
    PA-MPJPE, and with a camera MPJPE of ``positions_mm`` against its markers
    with root (without a camera the world frame is the image's, so MPJPE is
    None).  ``prepared``: a :class:`KeypointPlan` from
    :func:`prepare_keypoints`, reused (seeds); its track wins over ``track``."""
    from .estimate import REFINE_KEY, _refine_search, _search, _warn_unweighed, check_seed, refine_config

    seed = check_seed(seed)
    refine_cfg = refine_config(refine, refine_options)
    if len(keypoints) == 0:
        raise DataError("no keypoint frames to estimate from")
    mask = np.asarray(keypoints.mask, bool)
    if not mask.any(axis=1).all():
        empty = [int(f) for f, m in zip(keypoints.frames, mask) if not m.any()]
        raise DataError(f"no keypoint observed at frame(s) {', '.join(map(str, empty[:5]))}: nothing to estimate from")
    if prepared is None:
        obs_model = keypoint_observation_model(camera, keypoints.format, sigma_px=sigma_px, truncate_px=truncate_px,
                                               **(observation_options or {}))
        prepared = prepare_keypoints(model, obs_model, sampler=sampler, particles=particles, layers=layers,
                                     options=options, track=track)
    if not isinstance(prepared, KeypointPlan):
        raise DataError("estimate_keypoints: prepared must be a KeypointPlan (prepare_keypoints)")
    bound, s = prepared.first
    if refine_cfg.method != "none":
        from .refine import hgplvm_of

        hgplvm_of(bound, refine_cfg.method)
    dtype = jnp.result_type(float)
    points = jnp.asarray(np.where(mask[..., None], keypoints.points, np.nan), dtype)
    obs = jax.vmap(observe)(points, jnp.asarray(mask, dtype))
    key = jax.random.PRNGKey(seed)
    cfg = prepared.track
    passes = cfg.passes if prepared.tracked is not None else 0
    label = lambda what: progress and f"{s.name} search, pass {what}"
    res, seconds, compile_seconds = _search(s, jax.random.split(key, len(keypoints)), obs,
                                            label(f"1/{passes + 1} (frames alone)"))
    _warn_unweighed(s.name, keypoints.frames, res)
    evaluations = int(np.sum(res.logdensity_evaluations))
    t = np.asarray(keypoints.frames, np.float64)
    search_obs = obs
    for k in range(passes):
        w = _normalised(res.weights)
        em = np.asarray(bound.markers_batch(res.expected_pose))
        root, heading, scale, _, _ = _summaries(bound.observation_model, em, res.particles, w, search_obs)
        search_obs = jax.vmap(anchored)(obs, jnp.asarray(robust_line(t, root, cfg.window), dtype),
                                        jnp.asarray(robust_heading_line(t, heading, cfg.window), dtype),
                                        jnp.asarray(robust_line(t, scale, cfg.window), dtype))
        bound, s = prepared.tracked
        keys = jax.random.split(jax.random.fold_in(key, k + 1), len(keypoints))
        res, sec, comp = _search(s, keys, search_obs, label(f"{k + 2}/{passes + 1} (tracked)"))
        _warn_unweighed(s.name, keypoints.frames, res)
        evaluations += int(np.sum(res.logdensity_evaluations))
        seconds += sec
        compile_seconds += comp
    obs_model = bound.observation_model
    if refine_cfg.method != "none":
        keys = jax.random.split(jax.random.fold_in(key, REFINE_KEY), len(keypoints))
        res, extra, rs, _ = _refine_search(bound, res, keys, search_obs, refine_cfg,
                                           progress and f"refine ({refine_cfg.method})")
        evaluations += int(np.sum(extra))
        seconds += rs
    w = _normalised(res.weights)
    em = np.asarray(bound.markers_batch(res.expected_pose))
    root, heading, _, uv, positions = _summaries(obs_model, em, res.particles, w, search_obs)
    diff = np.linalg.norm(np.where(mask[..., None], uv - np.nan_to_num(np.asarray(keypoints.points)), 0.0), axis=-1)
    reprojection = np.where(mask, diff, 0.0).sum(1) / mask.sum(1)
    out = KeypointEstimate(
        sampler=s.name, frames=[int(f) for f in keypoints.frames], positions_mm=positions,
        root_positions_mm=root, headings=heading, expected_pose=np.asarray(res.expected_pose),
        weights=w, particles={k: np.asarray(v) for k, v in res.particles.items()}, reprojection_px=reprojection,
        logdensity_evaluations=evaluations, seconds=seconds, compile_seconds=compile_seconds,
        refine=refine_cfg.method, observation_model=obs_model, model=bound, projected_px=uv,
        tracked_passes=passes,
        observed_px=np.where(mask[..., None], np.asarray(keypoints.points, np.float64), np.nan), observed_mask=mask)
    if truth is not None:
        from .metrics import mpjpe_mm, pa_mpjpe_mm, three_errors_mm

        rows = _truth_rows(truth, out.frames)
        world = truth_world_markers(truth)[rows]
        out.truth_positions_mm = world
        if isinstance(obs_model, Perspective):  # without a camera the world frame is the image's
            out.mpjpe_mm = mpjpe_mm(positions, world)
        out.pa_mpjpe_mm = pa_mpjpe_mm(positions, world)
        zero_truth = np.asarray(bound.markers_batch(jnp.asarray(truth.poses[rows], dtype)))
        pm = np.asarray(bound.markers_batch(res.poses))
        names = ("optimistic_error_mm", "weighted_error_mm", "expected_error_mm")
        out.zero_root = dict(zip(names, three_errors_mm(pm, w, em, zero_truth)))
    return out


def _normalised(weights):
    w = np.asarray(weights, np.float64)
    return w / w.sum(1, keepdims=True)
