"""Refinement: a final stage after any sampler's search for one frame (the
paper's §6: "a final dispersion and resampling stage could be conducted in
the full state space", after Raskin et al.).

:func:`refine` takes a sampler's :class:`samplers.base.Result` for a frame and
refines it by one of three methods (:data:`METHODS`; ``"none"`` returns it as
it is).  Below, ``x_l`` is leaf ``l``'s latent, ``X_l`` (T, q) its training
latents, ``h`` the kernel-density bandwidth, ``f`` the observation model's
free parameters (the 2D pelvis offset, prior N(0, sd²)), ``p`` a 50-D pose
(degrees), ``μ_l(x), σ²_l(x)`` leaf ``l``'s GP predictive over its pose
channels ``p_l`` and ``z`` the observation:

- ``"latent"``: the ``num_best`` (K) particles of largest log-likelihood, each
  maximised over its leaf latents and free parameters (the nodes above the
  leaves no longer matter: every leaf is independent, as in the deepest
  :meth:`~hgp_ppl.model.HGPLVM.backed_off` target)::

      log p_latent(x, f) = log p(z | decode(x), f) + Σ_l log KDE(x_l; X_l, h) + log p(f)

- ``"pose"``: the K best, each maximised in the full pose space, the leaf
  GPs' predictives as the pose prior; the leaf latents stay the particle's
  (default), or with ``joint_latents`` move too, under their kernel
  densities (measured worse on §5.1: docs/refinement.md).  By default
  (``latent_first``) the K particles are first refined by ``"latent"`` and the
  pose optimisation starts from them, the pose prior at their refined latents
  (the best measured; twice the cost of ``"latent"``)::

      log p_pose(p, x, f) = log p(z | p, f) + Σ_l log N(p_l; μ_l(x_l), σ²_l(x_l))
                            [+ Σ_l log KDE(x_l; X_l, h)] + log p(f)

- ``"pose-apf"``: all N particles, resampled by their search weights, then
  ``layers`` annealed layers in pose space (leaf latents fixed: they set the
  pose prior): disperse each pose by N(0, c_r σ²_l(x_l)) per leaf and each
  free parameter by N(0, c_r sd²), with ``c_r = dispersion · α^r`` (the APF's
  cumulative Σ_r rescaling), weigh by ``[p(z | p, f) Π_l N(p_l; μ_l, σ²_l)
  p(f)]^β`` with β chosen so that the survival rate is α
  (:func:`samplers.apf.bisect_beta`), and resample (systematic) between
  layers; the last layer's tempered weights are returned.

The gradient methods use Adam (:mod:`optax`) for ``steps`` steps on a
preconditioned parametrisation (latents as they are, free parameters in
units of their prior sd, poses in units of the start's predictive sd), so one
learning rate serves every coordinate; the best iterate seen is kept, so the
refined log-density of a particle is never below its start.  Their refined
Result holds the K refined particles with **weights ∝ exp(refined
log-density)**, normalised, so the expected pose is the weighted mean of
the K refined poses.

Counting: every evaluation of a log-density (or of it and its gradient) for
one particle counts one.  ``latent`` and ``pose``: ``N + K · (steps + 1)`` per
frame (the likelihood of all N particles, to pick the K of largest
likelihood — not the K of largest weight, which for an MCMC sampler's
equally weighted draws would be arbitrary —; ``steps`` value-and-gradient
calls and one value at the last iterate;
``pose`` with ``latent_first``, its default: twice that);
``pose-apf``: ``N · layers``.  :func:`refine` returns them as
``extra_evaluations``; the refined Result's ``logdensity_evaluations`` is the
search's plus these.

The model is an :class:`~hgp_ppl.model.HGPLVM` or a
:class:`~hgp_ppl.backed_off.BackedOff` of one (its positions hold every leaf
and the free parameters); anything else (the GPDM baseline) is a
:class:`~hgp_ppl.errors.DataError`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from samplers import _checks, apf, base, resampling

from .backed_off import BackedOff, kernel_density_logpdf
from .errors import DataError
from .model import HGPLVM

METHODS = ("none", "latent", "pose", "pose-apf")
LOG_2PI = float(np.log(2 * np.pi))


# ---------------------------------------------------------------- configuration


@dataclass(frozen=True)
class RefineConfig:
    """The refinement's options (checked here: a bad value is a ValueError
    saying what was expected).  Units: latents in their latent space, poses
    in degrees; ``learning_rate`` is an Adam step in the preconditioned units
    of the module docstring."""

    method: str = "latent"
    num_best: int = 10  # K: particles refined by latent / pose (at most N)
    steps: int = 60  # Adam steps per particle (latent / pose)
    learning_rate: float = 0.05
    joint_latents: bool = False  # pose: move the leaf latents jointly with the pose (measured worse)
    latent_first: bool = True  # pose: refine the latents first (the latent method), then the pose (measured best)
    layers: int = 5  # pose-apf: annealed layers
    survival_rate: float = 0.5  # pose-apf: α
    dispersion: float = 0.5  # pose-apf: c, the first layer's dispersion as a multiple of σ²_l
    bandwidth: float | None = None  # kernel density's h; None: the model's (root bandwidth)
    resampling: str = "systematic"  # pose-apf
    bisection_steps: int = 30  # pose-apf: β bisection

    def __post_init__(self):
        def put(name, value):
            object.__setattr__(self, name, value)

        _checks.choice("refine method", self.method, METHODS)
        put("num_best", _checks.integer("num_best", self.num_best, minimum=1))
        put("steps", _checks.integer("steps", self.steps, minimum=1))
        put("learning_rate", _checks.real("learning_rate", self.learning_rate, above=0))
        if not isinstance(self.joint_latents, (bool, np.bool_)):
            raise ValueError(f"joint_latents must be True or False, got {self.joint_latents!r}")  # noqa: TRY004
        put("joint_latents", bool(self.joint_latents))
        if not isinstance(self.latent_first, (bool, np.bool_)):
            raise ValueError(f"latent_first must be True or False, got {self.latent_first!r}")  # noqa: TRY004
        put("latent_first", bool(self.latent_first))
        put("layers", _checks.integer("layers", self.layers, minimum=1))
        put("survival_rate", _checks.real("survival_rate", self.survival_rate, above=0, at_most=1))
        put("dispersion", _checks.real("dispersion", self.dispersion, above=0))
        if self.bandwidth is not None:
            put("bandwidth", _checks.real("bandwidth", self.bandwidth, above=0))
        _checks.choice("resampling", self.resampling, resampling.SCHEMES)
        put("bisection_steps", _checks.integer("bisection_steps", self.bisection_steps, minimum=1))

    def evaluations(self, num_particles: int) -> int:
        """Extra log-density evaluations per frame for a search of ``num_particles``."""
        if self.method == "none":
            return 0
        if self.method == "pose-apf":
            return num_particles * self.layers
        k = min(self.num_best, num_particles)
        stages = 2 if self.method == "pose" and self.latent_first else 1
        ranking = num_particles if k < num_particles else 0  # the likelihood of every particle, to pick the K
        return ranking + stages * k * (self.steps + 1)


def config_of(method: str = "latent", options: dict | None = None) -> RefineConfig:
    """A :class:`RefineConfig` for ``method`` with ``options`` (ValueError on bad ones)."""
    options = dict(options or {})
    if "method" in options and options["method"] != method:
        raise ValueError(f"refine method given twice: {method!r} and options' {options['method']!r}")
    options.pop("method", None)
    fields = set(RefineConfig.__dataclass_fields__) - {"method"}
    unknown = sorted(set(options) - fields)
    if unknown:
        raise ValueError(f"unknown refine option(s) {', '.join(unknown)}; expected any of {', '.join(sorted(fields))}")
    return RefineConfig(method=method, **options)


class RefineInfo(NamedTuple):
    """Diagnostics of one refinement.  ``start``/``final``: the refined
    particles' log-densities before and after (latent, pose: the K; pose-apf:
    the N at the first and last layer); ``beta``, ``survival`` per pose-apf
    layer (empty otherwise); ``no_finite_likelihood`` (pose-apf: per layer)."""

    start: jax.Array
    final: jax.Array
    beta: jax.Array
    survival: jax.Array
    no_finite_likelihood: jax.Array


# ---------------------------------------------------------------- the model


def hgplvm_of(model, method: str = "refinement") -> HGPLVM:
    """The H-GPLVM behind ``model`` (itself, or a backed-off one's), else DataError."""
    m = model.model if isinstance(model, BackedOff) else model
    if not isinstance(m, HGPLVM):
        raise DataError(f"refinement ({method}) needs an H-GPLVM (hgp_ppl.model.HGPLVM, or a backed-off one) "
                        f"whose leaves set the pose; got {type(model).__name__}")
    return m


def _bandwidth(model, bandwidth=None):
    """``bandwidth``, else the model's: a backed-off target's, else the root's (possibly traced)."""
    if bandwidth is not None:
        return bandwidth
    return model.bandwidth if isinstance(model, BackedOff) else hgplvm_of(model).root_bandwidth


def _leaf_pose(hg: HGPLVM, leaf_values: dict):
    """Per-leaf arrays (..., d_l) in leaf order -> the 50-D pose (a gather)."""
    order = np.argsort(np.concatenate([np.asarray(c, int) for _, c in hg.leaf_channels]))
    return jnp.concatenate([leaf_values[leaf] for leaf, _ in hg.leaf_channels], -1)[..., order]


def _pose_prior(hg: HGPLVM, latents: dict):
    """The leaves' predictive (mean, var) at ``latents``, each as a 50-D pose."""
    preds = {leaf: hg.pose_conditional(leaf, latents[leaf]) for leaf, _ in hg.leaf_channels}
    return (_leaf_pose(hg, {k: v[0] for k, v in preds.items()}),
            _leaf_pose(hg, {k: v[1] for k, v in preds.items()}))


def _gauss(x, mean, var):
    return -0.5 * jnp.sum((x - mean) ** 2 / var + jnp.log(var) + LOG_2PI)


def _free(hg, position):
    return {name: position[name] for name in hg.free_parameters}


def log_likelihood(model, pose, free: dict, observation):
    """log p(z | pose, free parameters): kinematics and the observation model."""
    hg = hgplvm_of(model)
    return hg.observation_model.log_likelihood(hg.markers(pose), observation, free)


def latent_logdensity(model, leaves: dict, free: dict, observation, *, bandwidth=None):
    """``log p_latent`` (module docstring) of one particle's leaf latents and free parameters."""
    hg = hgplvm_of(model)
    h = _bandwidth(model, bandwidth)
    pose = hg.decode(leaves)
    kde = sum(kernel_density_logpdf(leaves[leaf], hg.node_latents[leaf], h) for leaf, _ in hg.leaf_channels)
    return log_likelihood(hg, pose, free, observation) + kde + hg.observation_model.log_prior(free)


def pose_logdensity(model, pose, leaves: dict, free: dict, observation, *, latent_prior: bool = True,
                    bandwidth=None):
    """``log p_pose`` (module docstring); ``latent_prior``: add the leaves' kernel densities."""
    hg = hgplvm_of(model)
    mean, var = _pose_prior(hg, leaves)
    total = log_likelihood(hg, pose, free, observation) + _gauss(pose, mean, var)
    if latent_prior:
        h = _bandwidth(model, bandwidth)
        total = total + sum(kernel_density_logpdf(leaves[leaf], hg.node_latents[leaf], h)
                            for leaf, _ in hg.leaf_channels)
    return total + hg.observation_model.log_prior(free)


# ---------------------------------------------------------------- the optimiser


def _finite(v):
    return jnp.where(jnp.isfinite(v), v, -jnp.inf)


def maximise(objective, start, *, steps: int, learning_rate: float):
    """Adam ascent of ``objective`` from ``start`` (a PyTree) for ``steps``
    steps; the best iterate evaluated (the start, the ``steps`` − 1 that follow
    and the last) and its value, the start's value, and the best value after
    each step.  ``steps`` + 1 evaluations."""
    opt = optax.chain(optax.zero_nans(), optax.adam(learning_rate))
    value_and_grad = jax.value_and_grad(lambda p: -objective(p))
    pick = lambda better, a, b: jax.tree.map(lambda u, v: jnp.where(better, u, v), a, b)

    def step(carry, _):
        p, state, best, best_v = carry
        v, g = value_and_grad(p)
        v = _finite(-v)
        better = v > best_v
        best, best_v = pick(better, p, best), jnp.where(better, v, best_v)
        updates, state = opt.update(g, state, p)
        return (optax.apply_updates(p, updates), state, best, best_v), (v, best_v)

    carry = (start, opt.init(start), start, jnp.asarray(-jnp.inf))
    (p, _, best, best_v), (values, trace) = jax.lax.scan(step, carry, None, length=steps)
    v = _finite(objective(p))
    better = v > best_v
    return pick(better, p, best), jnp.where(better, v, best_v), values[0], trace


# ---------------------------------------------------------------- the methods


def _top(hg, result, observation, k):
    """The K particles to refine: those of largest log-likelihood, and the
    evaluations that cost (N; none when all N are refined).  Not by weight: an
    MCMC sampler's draws carry equal weights, so their top-K by weight would be
    whichever came first; for the APF, whose final weights are a power of the
    likelihood, the two orders agree."""
    n = result.weights.shape[0]
    if k >= n:
        return jnp.arange(n), 0
    free = {m: result.particles[m] for m in hg.free_parameters}
    ll = jax.vmap(lambda pose, f: log_likelihood(hg, pose, f, observation))(result.poses, free)
    _, idx = jax.lax.top_k(jnp.where(jnp.isfinite(ll), ll, -jnp.inf), k)
    return idx, n


def _leaves(hg, particles):
    missing = [leaf for leaf, _ in hg.leaf_channels if leaf not in particles]
    if missing:
        raise DataError(f"refinement needs every leaf's latent in the particles; missing {', '.join(missing)}")
    return {leaf: particles[leaf] for leaf, _ in hg.leaf_channels}


def _finish(result, particles, poses, logdens, comps, extra, info):
    w, none = apf.tempered_weights(logdens, 1.0)
    info = info._replace(no_finite_likelihood=jnp.atleast_1d(none))
    evals = jnp.asarray(result.logdensity_evaluations, jnp.int32) + extra
    return base.Result(particles, w, poses, base.expected_pose(poses, w), info, evals, comps)


def _chosen(hg, result, observation, config):
    """K, the indices of the K particles to refine, the evaluations ranking them cost, and their positions."""
    k = min(config.num_best, result.weights.shape[0])
    idx, ranked = _top(hg, result, observation, k)
    return k, idx, ranked, jax.tree.map(lambda v: v[idx], result.particles)


def _refine_latent(model, hg, result, observation, config):
    k, idx, ranked, chosen = _chosen(hg, result, observation, config)
    sds = hg.free_parameters
    h = _bandwidth(model, config.bandwidth)

    def one(position):
        start = {"leaves": _leaves(hg, position), "free": {m: position[m] / sd for m, sd in sds.items()}}
        obj = lambda p: latent_logdensity(hg, p["leaves"], {m: p["free"][m] * sd for m, sd in sds.items()},
                                          observation, bandwidth=h)
        best, v, v0, _ = maximise(obj, start, steps=config.steps, learning_rate=config.learning_rate)
        out = {**position, **best["leaves"], **{m: best["free"][m] * sd for m, sd in sds.items()}}
        return out, hg.decode(out), v, v0

    particles, poses, v, v0 = jax.vmap(one)(chosen)
    extra = jnp.asarray(ranked + k * (config.steps + 1), jnp.int32)
    info = RefineInfo(v0, v, jnp.zeros(0), jnp.zeros(0), jnp.zeros(1, bool))
    return _finish(result, particles, poses, v, result.components[idx], extra, info), extra


def _refine_pose(model, hg, result, observation, config):
    k, idx, ranked, chosen = _chosen(hg, result, observation, config)
    sds = hg.free_parameters
    h = _bandwidth(model, config.bandwidth)
    joint = config.joint_latents

    def one(position):
        leaves0 = _leaves(hg, position)
        mean0, var0 = _pose_prior(hg, leaves0)
        sd0 = jnp.sqrt(var0)
        start = {"pose": jnp.zeros_like(mean0), "free": {m: position[m] / sd for m, sd in sds.items()}}
        if joint:
            start["leaves"] = leaves0

        def unpack(p):
            return (mean0 + sd0 * p["pose"], p["leaves"] if joint else leaves0,
                    {m: p["free"][m] * sd for m, sd in sds.items()})

        def obj(p):
            pose, leaves, free = unpack(p)
            return pose_logdensity(hg, pose, leaves, free, observation, latent_prior=joint, bandwidth=h)

        best, v, v0, _ = maximise(obj, start, steps=config.steps, learning_rate=config.learning_rate)
        pose, leaves, free = unpack(best)
        return {**position, **leaves, **free}, pose, v, v0

    particles, poses, v, v0 = jax.vmap(one)(chosen)
    extra = jnp.asarray(ranked + k * (config.steps + 1), jnp.int32)
    info = RefineInfo(v0, v, jnp.zeros(0), jnp.zeros(0), jnp.zeros(1, bool))
    return _finish(result, particles, poses, v, result.components[idx], extra, info), extra


def _refine_pose_apf(model, hg, result, observation, rng_key, config):
    n = result.weights.shape[0]
    resample = resampling.scheme(config.resampling)
    sds = hg.free_parameters
    k_start, k_layers = jax.random.split(rng_key)
    # Resample by the search's weights first (no evaluation), so that every
    # layer starts from equally weighted particles.
    w0 = jnp.where(jnp.isfinite(result.weights), result.weights, 0.0)
    w0 = jnp.where(jnp.sum(w0) > 0, w0 / jnp.sum(w0), 1.0 / n)
    idx = resample(k_start, w0, n)
    particles = jax.tree.map(lambda v: v[idx], result.particles)
    poses, comps = result.poses[idx], result.components[idx]
    # The leaf latents stay: the pose prior per particle is computed once and
    # resampled with it (part of each particle's log-density evaluation).
    mean, var = jax.vmap(lambda pos: _pose_prior(hg, _leaves(hg, pos)))(particles)
    free = {m: particles[m] for m in sds}

    def logdens(pose, fr, mu, v):
        return (log_likelihood(hg, pose, fr, observation) + _gauss(pose, mu, v)
                + hg.observation_model.log_prior(fr))

    def layer(carry, inputs):
        poses, free, mean, var = carry
        key, c, last = inputs
        k_pose, k_free, k_res = jax.random.split(key, 3)
        poses = poses + jnp.sqrt(c * var) * jax.random.normal(k_pose, poses.shape, poses.dtype)
        keys = jax.random.split(k_free, max(1, len(sds)))
        free = {m: free[m] + sd * jnp.sqrt(c) * jax.random.normal(kk, free[m].shape, free[m].dtype)
                for kk, (m, sd) in zip(keys, sds.items())}
        ld = jax.vmap(logdens)(poses, free, mean, var)
        beta = apf.bisect_beta(ld, config.survival_rate, config.bisection_steps)
        w, none = apf.tempered_weights(ld, beta)
        survival = 1.0 / jnp.sum(w**2) / n
        j = jnp.where(last, jnp.arange(n), resample(k_res, w, n))
        carry = (poses[j], {m: v[j] for m, v in free.items()}, mean[j], var[j])
        return carry, (ld, w, j, beta, survival, none)

    L = config.layers
    scales = jnp.asarray(config.dispersion * config.survival_rate ** np.arange(L), poses.dtype)
    lasts = jnp.arange(L) == L - 1
    # The components and the other nodes follow each layer's resampling too.
    (poses, free, _, _), (lds, ws, js, betas, survivals, nones) = jax.lax.scan(
        layer, (poses, free, mean, var), (jax.random.split(k_layers, L), scales, lasts))

    def follow(ix, j):
        return ix[j], None

    order, _ = jax.lax.scan(follow, jnp.arange(n), js)
    particles = {**jax.tree.map(lambda v: v[order], particles), **free}
    comps = comps[order]
    w = ws[-1]
    extra = jnp.asarray(n * L, jnp.int32)
    info = RefineInfo(lds[0], lds[-1], betas, survivals, nones)
    evals = jnp.asarray(result.logdensity_evaluations, jnp.int32) + extra
    return base.Result(particles, w, poses, base.expected_pose(poses, w), info, evals, comps), extra


# ---------------------------------------------------------------- entry points


def refine(model, result: base.Result, observation, rng_key, config: RefineConfig | None = None):
    """Refine ``result`` (one frame's search, particles (N, ...)) for
    ``observation``: ``(refined Result, extra_evaluations)``.  Pure JAX:
    jittable and vmappable (``config`` is static).  See the module docstring
    for what each method optimises, the refined weights and the counting."""
    config = config or RefineConfig()
    hg = hgplvm_of(model, config.method)
    if config.method == "none":
        return result, jnp.asarray(0, jnp.int32)
    if config.method == "latent":
        return _refine_latent(model, hg, result, observation, config)
    if config.method == "pose":
        if config.latent_first:
            result, first = _refine_latent(model, hg, result, observation, config)
            result, second = _refine_pose(model, hg, result, observation, config)
            return result, first + second
        return _refine_pose(model, hg, result, observation, config)
    return _refine_pose_apf(model, hg, result, observation, rng_key, config)


@partial(jax.jit, static_argnames="config")
@base.counted("refine.refine_frames")
def _refine_frames(model, results, observations, rng_keys, config):
    return jax.vmap(lambda r, o, k: refine(model, r, o, k, config))(results, observations, rng_keys)


def refine_frames(model, results: base.Result, observations, rng_keys, config: RefineConfig | None = None):
    """:func:`refine` over a leading frame axis of ``results`` (from a
    sampler's ``run_frames``), ``observations`` and ``rng_keys`` (one per
    frame, or one key split), compiled once per configuration and model
    shapes (the model is a jit argument); ``(refined Results, extra (F,))``."""
    config = config or RefineConfig()
    hgplvm_of(model, config.method)
    num = base.num_frames(observations)
    if config.method == "none":
        return results, jnp.zeros(num, jnp.int32)
    keys = base.frame_keys(rng_keys, num)
    # Only what refinement reads travels into the compiled call (not the search's info).
    slim = results._replace(info=None)
    return _refine_frames(model, slim, observations, keys, config)
