"""Pose estimation on a test trial with any registered sampler, and its errors.

:func:`estimate` renders the test frames' 15 markers (zero root: distances do
not depend on it), builds the observation of each frame (3D markers, or their
orthographic 2D image), runs the sampler over all frames (batched, in chunks
so a progress bar can move) and scores every frame with the optimistic,
weighted and expected-pose errors of SPEC.md.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from .data import Trial
from .errors import DataError
from .kinematics import MARKER_NAMES
from .metrics import BODY_PARTS, three_errors_mm
from .observation import Markers3D, Orthographic2D, observe

#: Chunk of frames per batched sampler call (one compilation, a moving progress bar).
CHUNK = 16


@dataclass
class Estimate:
    sampler: str
    frames: list[int]
    optimistic_error_mm: np.ndarray  # (F,)
    weighted_error_mm: np.ndarray
    expected_error_mm: np.ndarray
    logdensity_evaluations: int
    seconds: float  # the search over all frames, after compilation
    compile_seconds: float
    poses: np.ndarray = field(repr=False)  # (F, N, 50) final particles' poses
    weights: np.ndarray = field(repr=False)  # (F, N)
    expected_pose: np.ndarray = field(repr=False)  # (F, 50)
    truth_markers: np.ndarray = field(repr=False)  # (F, 15, 3)
    particles: dict = field(repr=False, default_factory=dict)  # trace PyTree (F, N, ...)
    parts: dict = field(default_factory=dict)  # body part -> {error name: (F,)}, 3D
    reprojection: dict = field(default_factory=dict)  # 2D: {error name: (F,)} over observed markers
    observed_points: np.ndarray | None = field(repr=False, default=None)  # (F, 15, d) as observed (noisy)
    image_truth: np.ndarray | None = field(repr=False, default=None)  # (F, 15, d) noiseless
    mask: np.ndarray | None = field(repr=False, default=None)  # (F, 15)

    def to_json(self) -> dict:
        """The ``hgp-ppl estimate --json`` shape."""
        return {
            "sampler": self.sampler,
            "frames": list(map(int, self.frames)),
            "optimistic_error_mm": float(np.mean(self.optimistic_error_mm)),
            "weighted_error_mm": float(np.mean(self.weighted_error_mm)),
            "expected_error_mm": float(np.mean(self.expected_error_mm)),
            "per_frame": {
                "optimistic_error_mm": [float(v) for v in self.optimistic_error_mm],
                "weighted_error_mm": [float(v) for v in self.weighted_error_mm],
                "expected_error_mm": [float(v) for v in self.expected_error_mm],
            },
            "logdensity_evaluations": int(self.logdensity_evaluations),
            "seconds": float(self.seconds),
            "compile_seconds": float(self.compile_seconds),
            "parts": {part: {k: float(np.mean(v)) for k, v in errs.items()} for part, errs in self.parts.items()},
            **({"reprojection_error_mm": {k: float(np.mean(v)) for k, v in self.reprojection.items()}}
               if self.reprojection else {}),
        }


def parse_missing(names) -> np.ndarray:
    """Observation mask (15,) from marker names to leave out."""
    mask = np.ones(len(MARKER_NAMES))
    for name in names:
        if name not in MARKER_NAMES:
            raise DataError(f"unknown marker {name!r}; expected one of {', '.join(MARKER_NAMES)}")
        mask[MARKER_NAMES.index(name)] = 0.0
    if mask.sum() == 0:
        raise DataError("every marker is missing: nothing to estimate from")
    return mask


def observation_model(kind, *, sigma_mm: float | None = None, truncate_mm: float | None = None):
    """``"3d"`` or ``"2d"`` (or an observation model, returned as it is)."""
    if not isinstance(kind, str):
        return kind
    if kind == "3d":
        return Markers3D(sigma_mm=sigma_mm or 50.0, truncate_mm=truncate_mm)
    if kind == "2d":
        return Orthographic2D(sigma_mm=sigma_mm or 10.0, truncate_mm=truncate_mm)
    raise DataError(f"observation {kind!r}: expected 3d or 2d")


def sampler_options(name: str, model, *, particles: int, layers: int) -> dict:
    """Options giving each sampler the same log-density budget (particles × layers)."""
    if name == "apf":
        return {"num_particles": particles, "num_layers": layers}
    budget = particles * layers
    if name == "emcee":
        dim = sum(model.latent_dim(n) for n in model.node_names)
        walkers = 2 * dim + 4  # emcee needs more than twice the dimension (+1 for a 2D pelvis offset)
        steps = max(2, budget // (walkers * len(model.activities)))
        return {"num_walkers": walkers, "num_steps": steps}
    if name == "smc":
        return {"num_particles": particles, "budget": budget}
    return {}


def prepare(model, sampler: str = "apf", *, particles: int = 100, layers: int = 10, observation: str = "3d",
            options: dict | None = None):
    """The model with the observation model bound, and the sampler built for it.

    Building (and so compiling) is the expensive part: pass the pair to
    :func:`estimate` as ``prepared`` to reuse it across seeds."""
    from samplers import base

    model = model.with_observation_model(observation_model(observation))
    opts = sampler_options(sampler, model, particles=particles, layers=layers)
    opts.update(options or {})
    return model, base.make(sampler, model, **opts)


def estimate(
    model,
    trial: Trial,
    *,
    sampler: str = "apf",
    particles: int = 100,
    layers: int = 10,
    seed: int = 0,
    observation: str = "3d",
    missing=(),
    masks=None,
    noise_mm: float | None = None,
    options: dict | None = None,
    progress: bool = True,
    prepared=None,
) -> Estimate:
    """Estimate every frame of ``trial`` independently and score it.

    ``missing``: marker names left out of every frame; ``masks`` (F, 15): a
    per-frame observation mask instead.  ``noise_mm``: sd of Gaussian noise
    added to the observed points (seeded; default 0 for 3D, 10 mm for 2D).
    2D observations are the orthographic (z, y) image of the test markers with
    zero root rotation and the root's true translation along z; hypotheses are
    rendered with zero root and the particle's pelvis offset.
    ``prepared``: a ``(model, sampler)`` pair from :func:`prepare` (then
    ``sampler``, ``particles``, ``layers``, ``observation`` and ``options`` are
    taken as given to it)."""
    from tqdm.auto import tqdm

    if prepared is None:
        prepared = prepare(model, sampler, particles=particles, layers=layers, observation=observation,
                           options=options)
    model, s = prepared
    sampler = s.name
    obs_model = model.observation_model
    truth = np.asarray(jax.vmap(model.markers)(jnp.asarray(trial.poses, jnp.float32)))
    n = truth.shape[0]
    if masks is None:
        masks = np.tile(parse_missing(missing), (n, 1))
    masks = np.asarray(masks, dtype=np.float32)
    if masks.shape != (n, len(MARKER_NAMES)):
        raise DataError(f"masks: expected shape ({n}, {len(MARKER_NAMES)}), got {masks.shape}")
    two_d = obs_model.dims == 2
    shifted = truth.copy()
    if two_d:  # the subject moves along z by its true root translation
        tz = trial.skeleton.root_order.index("tz")
        shifted[..., 2] += (trial.root[:, tz] * trial.skeleton.mm_per_unit)[:, None]
    image = np.asarray(jax.vmap(lambda m: obs_model.render(m))(jnp.asarray(shifted)))
    noise_mm = (10.0 if two_d else 0.0) if noise_mm is None else float(noise_mm)
    key, noise_key = jax.random.split(jax.random.PRNGKey(seed))
    points = image + noise_mm * np.asarray(jax.random.normal(noise_key, image.shape))
    obs = jax.vmap(observe)(jnp.asarray(points, jnp.float32), jnp.asarray(masks))
    keys = jax.random.split(key, n)
    size = max(1, min(CHUNK, -(-n // 2)))  # at least two chunks, so compilation can be told apart
    chunks = [np.arange(lo, min(lo + size, n)) for lo in range(0, n, size)]
    padded = [np.concatenate([i, np.full(size - len(i), i[-1])]) for i in chunks]  # one shape, one compile
    # The first chunk pays for compilation: its excess over the other chunks'
    # median is reported as compilation, the rest as search.
    chunk_seconds, results = [], []
    bar = tqdm(total=n, desc=f"{sampler} search", unit="frame", disable=not progress)
    for idx, pad in zip(chunks, padded):
        start = time.perf_counter()
        r = jax.block_until_ready(s.run_frames(keys[pad], jax.tree.map(lambda x, p=pad: x[p], obs)))
        chunk_seconds.append(time.perf_counter() - start)
        keep = len(idx)
        results.append(jax.tree.map(lambda x, k=keep: np.asarray(x)[:k], r))
        bar.update(len(idx))
    bar.close()
    typical = float(np.median(chunk_seconds[1:])) if len(chunk_seconds) > 1 else 0.0
    compile_seconds = max(0.0, chunk_seconds[0] - typical)
    seconds = float(np.sum(chunk_seconds)) - compile_seconds
    res = jax.tree.map(lambda *xs: np.concatenate(xs), *results)
    pm = np.asarray(jax.vmap(jax.vmap(model.markers))(jnp.asarray(res.poses)))
    em = np.asarray(jax.vmap(model.markers)(jnp.asarray(res.expected_pose)))
    w = res.weights / res.weights.sum(1, keepdims=True)
    opt, wtd, exp = three_errors_mm(pm, w, em, truth)
    names = ("optimistic_error_mm", "weighted_error_mm", "expected_error_mm")
    parts = {}
    for part, members in BODY_PARTS.items():
        idx = np.asarray([MARKER_NAMES.index(m) for m in members])
        parts[part] = dict(zip(names, three_errors_mm(pm[:, :, idx], w, em[:, idx], truth[:, idx])))
    reprojection = {}
    if two_d:
        extras = {k: v for k, v in res.particles.items() if k == "pelvis_offset"}
        proj = np.asarray(jax.vmap(jax.vmap(obs_model.render))(jnp.asarray(pm), extras))
        mean_extra = {k: (w * v).sum(1) for k, v in extras.items()}
        eproj = np.asarray(jax.vmap(obs_model.render)(jnp.asarray(em), mean_extra))
        reprojection = dict(zip(names, three_errors_mm(proj, w, eproj, image, masks)))
    return Estimate(
        sampler=sampler,
        frames=[int(f) for f in trial.frame_numbers],
        optimistic_error_mm=opt,
        weighted_error_mm=wtd,
        expected_error_mm=exp,
        logdensity_evaluations=int(np.sum(res.logdensity_evaluations)),
        seconds=seconds,
        compile_seconds=compile_seconds,
        poses=res.poses,
        weights=w,
        expected_pose=res.expected_pose,
        truth_markers=truth,
        particles=res.particles,
        parts=parts,
        reprojection=reprojection,
        observed_points=points,
        image_truth=image,
        mask=masks,
    )
