"""Pose estimation on a test trial with any registered sampler, and its errors.

:func:`estimate` takes the observations of the test frames from
:func:`hgp_ppl.synthesis.synthesise` (3D markers, or their orthographic 2D
image, with seeded noise and per-frame masks), runs the sampler over all
frames (batched, in chunks so a progress bar can move) and scores every frame
with the optimistic, weighted and expected-pose errors (docs/reproduce-novel-pose.md), per body
part, and (2D) the reprojection error over the observed markers.

Faults: a sampler's bad option (its ValueError, or a budget it cannot spend)
and a request that cannot fit in memory (:func:`check_memory`, before
anything runs) are :class:`~hgp_ppl.errors.DataError` naming the sampler.  A
frame no particle of which has a finite likelihood (the APF then weighs its
particles equally, ``info.no_finite_likelihood``), or for which a sampler
returns non-finite weights or poses, is not an error: the other frames are
kept, and :func:`estimate` **warns** (:class:`EstimateWarning`) naming the
frames.
"""

from __future__ import annotations

import os
import time
import warnings
from dataclasses import dataclass, field
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from .data import Trial
from .errors import DataError
from .kinematics import MARKER_NAMES
from .metrics import BODY_PARTS, three_errors_mm
from .observation import Markers3D, Orthographic2D
from .synthesis import synthesise

#: Frames per device in one batched sampler call (one compilation, a moving
#: progress bar); with D devices a call takes D·CHUNK frames (samplers/sharding.py).
CHUNK = 16

SEED_MAX = 2**32 - 1


class EstimateWarning(UserWarning):
    """Some frames could not be weighed (see the module docstring)."""


def check_seed(seed) -> int:
    """``seed`` if it is an integer in [0, 2³² − 1], else DataError."""
    import numbers

    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, numbers.Integral) or not 0 <= seed <= SEED_MAX:
        raise DataError(f"seed must be an integer in [0, {SEED_MAX}], got {seed!r}")
    return int(seed)


@dataclass
class Estimate:
    """What :func:`estimate` found for a trial's frames, with its errors against the truth.

    ``sampler``: the sampler's name; ``frames``: the AMC frame numbers (F);
    ``optimistic_error_mm``, ``weighted_error_mm``, ``expected_error_mm``: (F,) mm,
    the best particle's, the weighted mean of the particles', and the expected
    pose's mean marker error (:func:`~hgp_ppl.metrics.three_errors_mm`);
    ``logdensity_evaluations``: the search's and the refinement's;
    ``seconds``, ``compile_seconds``: the search over all frames after compilation,
    and the compilation; ``poses`` (F, N, 50), ``weights`` (F, N),
    ``expected_pose`` (F, 50): the final particles; ``truth_markers`` (F, 15, 3) mm;
    ``particles``: the position PyTree (F, N, ...); ``components`` (F, N): each
    particle's activity; ``parts``: body part -> the three errors (F,) each;
    ``reprojection`` (2D only): the three errors over observed markers in the image;
    ``image_offset`` (2D: (F,) mm), ``observed_points``, ``image_truth`` (F, 15, d),
    ``mask`` (F, 15): the image observation; ``refine``, ``refine_evaluations``,
    ``refine_seconds``, ``refine_compile_seconds``: the refinement after the search
    (:data:`hgp_ppl.refine.METHODS`); ``chains``: MCMC samplers' draws (F, chains, draws, D)."""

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
    particles: dict = field(repr=False, default_factory=dict)  # position PyTree (F, N, ...)
    components: np.ndarray | None = field(repr=False, default=None)  # (F, N) each particle's activity
    parts: dict = field(default_factory=dict)  # body part -> {error name: (F,)}, 3D
    reprojection: dict = field(default_factory=dict)  # 2D: {error name: (F,)} over observed markers
    image_offset: np.ndarray | None = field(repr=False, default=None)  # 2D: (F,) expected pelvis position (mm)
    observed_points: np.ndarray | None = field(repr=False, default=None)  # (F, 15, d) as observed (noisy)
    image_truth: np.ndarray | None = field(repr=False, default=None)  # (F, 15, d) noiseless
    mask: np.ndarray | None = field(repr=False, default=None)  # (F, 15)
    refine: str = "none"  # the refinement after the search (hgp_ppl.refine.METHODS)
    refine_evaluations: int = 0  # its log-density evaluations (included in logdensity_evaluations)
    refine_seconds: float = 0.0  # the refinement over all frames, after compilation
    refine_compile_seconds: float = field(repr=False, default=0.0)
    chains: np.ndarray | None = field(repr=False, default=None)  # MCMC samplers: (F, chains, draws, D), see _chains
    chain_components: np.ndarray | None = field(repr=False, default=None)  # (F, chains): each chain's activity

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
            "refine": self.refine,
            "refine_evaluations": int(self.refine_evaluations),
            "refine_seconds": float(self.refine_seconds),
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


def sampler_options(model, sampler: str, *, particles: int | None = None, layers: int | None = None,
                    budget: int | None = None, options: dict | None = None) -> dict:
    """The options :func:`prepare` builds ``sampler`` with: its translation
    (``budget_options``) of ``particles`` × ``layers`` evaluations per frame, or
    of ``budget`` evaluations per frame (the APF: ``budget // layers``
    particles × ``layers``, 10 layers unless given; every other sampler: the
    budget of an APF of ``budget // 10`` particles × 10 layers), then ``options``
    on top.  A budget together with ``particles`` is a DataError."""
    from samplers import base

    if budget is not None:
        if particles is not None:
            raise DataError("give a budget or particles (× layers), not both")
        if isinstance(budget, bool) or not isinstance(budget, (int, np.integer)) or budget < 20:
            raise DataError(f"budget {budget!r}: expected a whole number of evaluations per frame, at least 20")
        if sampler == "apf":
            layers = layers or 10
            particles = max(2, int(budget) // layers)
        else:
            particles, layers = max(2, int(budget) // 10), 10
    opts = base.budget_options(sampler, model, particles=particles, layers=layers)
    opts.update(options or {})
    return opts


def prepare(model, sampler: str = "apf", *, particles: int | None = None, layers: int | None = None,
            observation: str = "3d", options: dict | None = None, budget: int | None = None):
    """The model with the observation model bound, and the sampler built for it.

    ``particles`` × ``layers``, or ``budget``, is the budget of log-density
    evaluations per frame (None: 100 × 10, or the sampler's own defaults;
    :func:`sampler_options`); each sampler
    translates it into its own options (``budget_options`` of its factory; a
    sampler without one refuses an explicit budget).  ``options`` are passed
    to the sampler on top.  Building (and so compiling) is the expensive part:
    pass the pair to :func:`estimate` as ``prepared`` to reuse it across seeds.

    A sampler's ValueError (a bad option, a budget it cannot spend), an
    unknown sampler and a request too big for memory (:func:`check_memory`)
    are :class:`~hgp_ppl.errors.DataError` naming the sampler."""
    from samplers import base

    model = model.with_observation_model(observation_model(observation))
    try:
        base.get(sampler)
    except KeyError as err:
        raise DataError(err.args[0]) from None
    try:
        opts = sampler_options(model, sampler, particles=particles, layers=layers, budget=budget, options=options)
        check_memory(model, sampler, opts)
        built = base.make(sampler, model, **opts)
    except DataError:
        raise
    except ValueError as err:  # a sampler's bad option, or a budget it cannot spend (BudgetError)
        text = str(err)
        named = text if text.startswith(f"sampler {sampler!r}") else f"sampler {sampler!r}: {text}"
        raise DataError(named) from err
    return model, built


# ---------------------------------------------------------------- memory


def available_memory() -> tuple[int, str]:
    """Bytes free for a search and where: the accelerator's, else the host's
    (``MemAvailable`` of /proc/meminfo, else all physical memory)."""
    dev = jax.devices()[0]
    try:
        stats = (dev.memory_stats() if dev.platform != "cpu" else None) or {}
    except Exception:  # noqa: BLE001 - a backend without statistics: fall back to the host's
        stats = {}
    if "bytes_limit" in stats:
        return int(stats["bytes_limit"]) - int(stats.get("bytes_in_use", 0)), f"{dev.platform} memory"
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024, "available memory"
    except (OSError, ValueError, IndexError):
        pass
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"), "physical memory"


def _bytes(n: float) -> str:
    for unit in ("B", "KB", "MB", "GB", "TB", "PB"):
        if n < 1000 or unit == "PB":
            return f"{n:.3g} {unit}"
        n /= 1000
    return f"{n:.3g} PB"  # pragma: no cover


def memory_needed(model, options: dict, frames: int = CHUNK) -> tuple[int, str] | None:
    """About how many bytes a sampler with ``options`` holds at once for
    ``frames`` frames, and the count it grows with (None: it does not say).

    Per particle (``num_particles``: the APF, SMC, plugins of that name) a
    frame holds, in float32 and twice over for the intermediates: the
    position, the pose, the rendered markers and one kernel row per node
    against the training points (an estimate, about 1.5× what XLA reports for
    the APF).  emcee (``num_walkers`` × ``num_steps``) keeps every step's
    walkers (the chain), per component."""
    from samplers import base

    position = jax.eval_shape(base.component(model, 0).sample_prior, jax.random.PRNGKey(0))
    dim = sum(int(np.prod(v.shape)) for v in jax.tree.leaves(position))
    if "num_particles" in options:
        pose = jax.eval_shape(base.component(model, 0).decode, position)
        markers = len(MARKER_NAMES) * int(getattr(getattr(model, "observation_model", None), "dims", 3))
        trained = getattr(model, "trained", None)
        rows = int(np.shape(getattr(trained, "poses", np.zeros((0,))))[0])
        nodes = len(getattr(model, "nodes", ("position",)))
        per_particle = 2 * 4 * (dim + int(np.prod(pose.shape)) + markers + rows * nodes)
        n = int(options["num_particles"])
        return n * per_particle * frames, f"{n} particles"
    if "num_walkers" in options and "num_steps" in options:
        walkers = int(options["num_walkers"]) * base.num_components(model)
        steps = int(options["num_steps"]) + 1
        return walkers * steps * (dim + 2) * 8 * frames, f"{walkers} walkers × {steps - 1} steps"
    return None


def check_memory(model, sampler: str, options: dict, frames: int = CHUNK) -> None:
    """DataError if the sampler's request (:func:`memory_needed`) exceeds the
    memory available (:func:`available_memory`), before anything is compiled."""
    need = memory_needed(model, options, frames)
    if need is None:
        return
    needed, what = need
    free, where = available_memory()
    if needed > free:
        raise DataError(f"sampler {sampler!r} with {what} would need about {_bytes(needed)} for a chunk of "
                        f"{frames} frames, more than the {_bytes(free)} of {where}; "
                        f"{'use fewer particles' if 'particles' in what else 'use a smaller budget'}")


#: (sampler, chunk size) pairs whose search has been compiled in this process: their
#: first chunk is not announced as compiling again.
_COMPILED_SEARCHES: set = set()


def _search(s, keys, obs, progress, on_chunk=None):
    """Run sampler ``s`` on every frame (keys and observations batched over
    frames), in chunks of one padded shape so it compiles once and the progress
    (``progress``: False, True or a stage label) can move; ``(result, search
    seconds, compile seconds)``."""
    from .progress import Stage, stage_label

    enabled, label = stage_label(progress, f"{s.name} search")
    n = len(keys)
    devices = jax.device_count()
    size = max(1, min(CHUNK, -(-n // (2 * devices))))  # at least two chunks, so compilation can be told apart
    # run_frames splits a chunk over the devices, `size` frames each (at most
    # CHUNK: what check_memory allows for), the blocks one device would run as
    # chunks; a multiple of D, so run_frames has no padding of its own to do.
    size *= devices
    chunks = [np.arange(lo, min(lo + size, n)) for lo in range(0, n, size)]
    padded = [np.concatenate([i, np.full(size - len(i), i[-1])]) for i in chunks]  # one shape, one compile
    # The first chunk pays for compilation: its excess over the other chunks'
    # median is reported as compilation, the rest as search.
    chunk_seconds, results = [], []
    bar = Stage(label, total=n, unit="frames", enabled=enabled)
    key = (id(s), size)
    if key not in _COMPILED_SEARCHES:
        bar.compiling()
        _COMPILED_SEARCHES.add(key)
    for idx, pad in zip(chunks, padded):
        start = time.perf_counter()
        r = jax.block_until_ready(s.run_frames(keys[pad], jax.tree.map(lambda x, p=pad: x[p], obs)))
        chunk_seconds.append(time.perf_counter() - start)
        keep = len(idx)
        results.append(jax.tree.map(lambda x, k=keep: np.asarray(x)[:k], r))
        bar.update(len(idx))
        if on_chunk is not None:
            on_chunk(idx, results[-1])
    bar.close()
    typical = float(np.median(chunk_seconds[1:])) if len(chunk_seconds) > 1 else 0.0
    compile_seconds = max(0.0, chunk_seconds[0] - typical)
    seconds = float(np.sum(chunk_seconds)) - compile_seconds
    return jax.tree.map(lambda *xs: np.concatenate(xs), *results), seconds, compile_seconds


#: Folded into the estimate's key for the refinement's keys: the search's keys stay as they were.
REFINE_KEY = 0x5EF1


def refine_config(refine: str, options: dict | None = None):
    """The :class:`~hgp_ppl.refine.RefineConfig` of ``refine`` (one of
    :data:`hgp_ppl.refine.METHODS`) and its options; DataError otherwise."""
    from .refine import METHODS, config_of

    if not isinstance(refine, str) or refine not in METHODS:
        raise DataError(f"refine {refine!r}: expected one of {', '.join(METHODS)}")
    try:
        return config_of(refine, options)
    except (TypeError, ValueError) as err:
        raise DataError(f"refine {refine!r}: {err}") from err


def _refine_search(model, res, keys, obs, config, progress, on_chunk=None):
    """:func:`hgp_ppl.refine.refine_frames` over the search's frames in the same
    chunks as :func:`_search` (one padded shape, one compilation);
    ``(refined result, extra evaluations (F,), seconds, compile seconds)``."""
    from .progress import Stage, stage_label
    from .refine import refine_frames

    enabled, label = stage_label(progress, f"refine ({config.method})")

    n = len(keys)
    devices = jax.device_count()
    size = max(1, min(CHUNK, -(-n // (2 * devices)))) * devices
    chunks = [np.arange(lo, min(lo + size, n)) for lo in range(0, n, size)]
    padded = [np.concatenate([i, np.full(size - len(i), i[-1])]) for i in chunks]
    chunk_seconds, results, extras = [], [], []
    bar = Stage(label, total=n, unit="frames", enabled=enabled)
    key = ("refine", config, size)
    if key not in _COMPILED_SEARCHES:
        bar.compiling()
        _COMPILED_SEARCHES.add(key)
    for idx, pad in zip(chunks, padded):
        take = lambda x, p=pad: np.asarray(x)[p]
        start = time.perf_counter()
        r, extra = jax.block_until_ready(refine_frames(model, jax.tree.map(take, res), jax.tree.map(take, obs),
                                                       keys[pad], config))
        chunk_seconds.append(time.perf_counter() - start)
        keep = len(idx)
        results.append(jax.tree.map(lambda x, k=keep: np.asarray(x)[:k], r))
        extras.append(np.asarray(extra)[:keep])
        bar.update(keep)
        if on_chunk is not None:
            on_chunk(idx, results[-1])
    bar.close()
    typical = float(np.median(chunk_seconds[1:])) if len(chunk_seconds) > 1 else 0.0
    compile_seconds = max(0.0, chunk_seconds[0] - typical)
    seconds = float(np.sum(chunk_seconds)) - compile_seconds
    return (jax.tree.map(lambda *xs: np.concatenate(xs), *results), np.concatenate(extras), seconds,
            compile_seconds)


def _chains(res):
    """The search's Markov chains, (F, chains, draws, D), and each chain's
    activity (F, chains), for R-hat and ESS; (None, None) for a sampler whose
    result is not a set of chains.

    NUTS and MALA (:mod:`samplers.mcmc`): their particles are the kept draws
    in (chain, draw) order, so the decoded poses reshape to (F, K, S, 50)
    (``info.active`` has one column per chain).  emcee: ``info.chain``, the
    walkers after every step, flattened position vectors, walkers as chains
    (the latent coordinates: decoding every step's walkers would cost more
    than the search)."""
    info = res.info
    comps = np.asarray(res.components)
    if hasattr(info, "integration_steps") and hasattr(info, "active"):
        poses = np.asarray(res.poses)
        k = int(np.shape(info.active)[-1])
        if k < 1 or poses.shape[1] % k:
            return None, None
        s = poses.shape[1] // k
        return poses.reshape(poses.shape[0], k, s, poses.shape[-1]), comps.reshape(comps.shape[0], k, s)[..., 0]
    chain = getattr(info, "chain", None)
    if chain is not None:
        leaves = [np.asarray(v) for v in jax.tree.leaves(chain)]  # (F, T, W, ...) each
        flat = np.concatenate([v.reshape(v.shape[:3] + (-1,)) for v in leaves], axis=-1)
        if comps.shape[1] != flat.shape[2]:
            return None, None
        return np.swapaxes(flat, 1, 2), comps  # (F, W, T, D), (F, W)
    return None, None


def _warn_unweighed(sampler: str, frame_numbers, res) -> None:
    """Warn (:class:`EstimateWarning`) naming the frames that could not be weighed."""
    frames = np.asarray(frame_numbers)
    flag = getattr(res.info, "no_finite_likelihood", None)
    if flag is not None:
        flag = np.asarray(flag).reshape(len(frames), -1).any(axis=1)
        if flag.any():
            warnings.warn(f"{sampler}: no particle had a finite likelihood at frame(s) "
                          f"{', '.join(map(str, frames[flag]))} (an observation the model cannot weigh, such as "
                          "points far out of range); their particles were weighted equally",
                          EstimateWarning, stacklevel=3)
    weights = np.asarray(res.weights).reshape(len(frames), -1)
    pose = np.asarray(res.expected_pose).reshape(len(frames), -1)
    bad = ~(np.isfinite(weights).all(1) & np.isfinite(pose).all(1))
    if bad.any():
        warnings.warn(f"{sampler}: non-finite weights or expected pose at frame(s) "
                      f"{', '.join(map(str, frames[bad]))}; their errors are not finite",
                      EstimateWarning, stacklevel=3)


@partial(jax.jit, static_argnums=0)
def _reproject_jit(obs_model, pm, em, free, w, obs):
    proj = jax.vmap(jax.vmap(obs_model.render, in_axes=(0, 0, None)))(pm, free, obs)
    mean_free = {k: jnp.sum(w * v, 1) for k, v in free.items()}
    eproj = jax.vmap(obs_model.render)(em, mean_free, obs)
    offset = jax.vmap(obs_model.offset)(mean_free, obs) if hasattr(obs_model, "offset") else None
    return proj, eproj, offset


def _reproject(obs_model, pm, em, free, w, obs):
    """Every particle's image and the expected pose's (with the weighted mean of
    the free parameters), and the image offset where the model has one: one
    compiled call (op by op, this compiled dozens of small programs per run)."""
    proj, eproj, offset = _reproject_jit(obs_model, pm, em, free, np.asarray(w, np.float32), obs)
    return np.asarray(proj), np.asarray(eproj), None if offset is None else np.asarray(offset)


ERROR_NAMES = ("optimistic_error_mm", "weighted_error_mm", "expected_error_mm")


def _score(model, res, truth):
    """The particles' markers (F, N, 15, 3), the expected poses' (F, 15, 3), the
    normalised weights (F, N) and the three errors (F,) each against ``truth``."""
    pm = np.asarray(model.markers_batch(res.poses))
    em = np.asarray(model.markers_batch(res.expected_pose))
    w = res.weights / res.weights.sum(1, keepdims=True)
    return pm, em, w, three_errors_mm(pm, w, em, truth)


def _chunk_scorer(model, frame_numbers, truth, on_frames):
    """``on_chunk(idx, result)`` for the search: scores the chunk's frames as
    :func:`estimate` scores all of them (:func:`_score`), and hands them to ``on_frames``."""
    def score(idx, r):
        errors = _score(model, r, truth[idx])[3]
        on_frames([int(frame_numbers[i]) for i in idx], dict(zip(ERROR_NAMES, (np.asarray(e) for e in errors))))

    return score


def estimate(
    model,
    trial: Trial,
    *,
    sampler: str = "apf",
    particles: int | None = None,
    layers: int | None = None,
    seed: int = 0,
    observation: str = "3d",
    missing=(),
    masks=None,
    noise_mm: float | None = None,
    options: dict | None = None,
    progress: bool | str = True,
    prepared=None,
    budget: int | None = None,
    on_frames=None,
    refine: str = "none",
    refine_options: dict | None = None,
) -> Estimate:
    """Estimate every frame of ``trial`` independently and score it.

    ``missing``: marker names left out of every frame; ``masks`` (F, 15): a
    per-frame observation mask instead.  ``noise_mm``: sd of Gaussian noise
    added to the observed points (seeded; default 0 for 3D, 10 mm for 2D).
    The observations are made by :func:`hgp_ppl.synthesis.synthesise`: 2D ones
    are the orthographic (z, y) image of the test markers with zero root
    rotation and the root's true translation along z; hypotheses are rendered
    with zero root and the particle's pelvis offset.  ``seed`` gives both the
    noise and the sampler's per-frame keys.
    ``progress``: False (silent), True (a stage labelled ``"<sampler> search"``)
    or the stage's label, e.g. ``"search hgplvm_apf seed 3/5"``
    (:mod:`hgp_ppl.progress`: a "compiling" line, then a bar on a terminal or
    plain lines elsewhere).
    ``budget``: log-density evaluations per frame instead of ``particles`` ×
    ``layers`` (:func:`sampler_options`).
    ``on_frames(frames, errors)``: called as each chunk of frames is done
    (searched, and refined when ``refine`` asks), with their AMC frame numbers
    and ``{error name: (k,) mm}``, the same numbers the result will hold.
    ``prepared``: a ``(model, sampler)`` pair from :func:`prepare` (then
    ``sampler``, ``particles``, ``layers``, ``observation`` and ``options`` are
    taken as given to it).  ``seed``: an integer in [0, 2³² − 1].

    ``refine``: a final stage on every frame's result (one of
    :data:`hgp_ppl.refine.METHODS`, ``refine_options`` its
    :class:`~hgp_ppl.refine.RefineConfig` options; docs/refinement.md), keyed
    from ``seed`` apart from the search, so the search is the same with or
    without it; then the refined result is scored, its evaluations are added
    to ``logdensity_evaluations`` (and reported as ``refine_evaluations``)
    and its time is ``refine_seconds`` (compilation apart).  A bad method or
    option, or a model without leaves (the GPDM), is a DataError.

    Frames that cannot be weighed are kept and reported by an
    :class:`EstimateWarning` naming them (see the module docstring)."""
    seed = check_seed(seed)
    refine_cfg = refine_config(refine, refine_options)
    if prepared is None:
        prepared = prepare(model, sampler, particles=particles, layers=layers, observation=observation,
                           options=options, budget=budget)
    model, s = prepared
    if refine_cfg.method != "none":
        from .refine import hgplvm_of

        hgplvm_of(model, refine_cfg.method)  # before the search: a GPDM fails now
    sampler = s.name
    obs_model = model.observation_model
    if masks is None:
        masks = np.tile(parse_missing(missing), (len(trial), 1))
    key, noise_key = jax.random.split(jax.random.PRNGKey(seed))
    syn = synthesise(model, trial, observation_model=obs_model, masks=masks, noise_mm=noise_mm, key=noise_key)
    truth, image, masks = syn.truth_markers, syn.image, syn.masks
    two_d = obs_model.dims == 2
    scored = None if on_frames is None else _chunk_scorer(model, trial.frame_numbers, truth, on_frames)
    res, seconds, compile_seconds = _search(s, jax.random.split(key, len(truth)), syn.observations, progress,
                                            None if refine_cfg.method != "none" else scored)
    chains, chain_components = _chains(res)
    _warn_unweighed(sampler, trial.frame_numbers, res)
    refine_evaluations, refine_seconds, refine_compile = 0, 0.0, 0.0
    if refine_cfg.method != "none":
        keys = jax.random.split(jax.random.fold_in(key, REFINE_KEY), len(truth))
        refine_progress = f"{progress}: refine ({refine_cfg.method})" if isinstance(progress, str) else progress
        res, extra, refine_seconds, refine_compile = _refine_search(model, res, keys, syn.observations, refine_cfg,
                                                                    refine_progress, scored)
        refine_evaluations = int(np.sum(extra))
        _warn_unweighed(f"{sampler} + {refine_cfg.method} refinement", trial.frame_numbers, res)
    pm, em, w, (opt, wtd, exp) = _score(model, res, truth)
    names = ERROR_NAMES
    parts = {}
    for part, members in BODY_PARTS.items():
        idx = np.asarray([MARKER_NAMES.index(m) for m in members])
        parts[part] = dict(zip(names, three_errors_mm(pm[:, :, idx], w, em[:, idx], truth[:, idx])))
    reprojection, image_offset = {}, None
    if two_d:
        # Hypotheses are rendered with their free parameters (the pelvis
        # offset, relative to the observation's anchor); the expected pose
        # with the weighted mean of them.
        free = {k: np.asarray(res.particles[k]) for k in obs_model.free_parameters}
        proj, eproj, image_offset = _reproject(obs_model, pm, em, free, w, syn.observations)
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
        components=res.components,
        parts=parts,
        reprojection=reprojection,
        image_offset=image_offset,
        observed_points=syn.points,
        image_truth=image,
        mask=masks,
        refine=refine_cfg.method,
        refine_evaluations=refine_evaluations,
        refine_seconds=refine_seconds,
        refine_compile_seconds=refine_compile,
        chains=chains,
        chain_components=chain_components,
    )
