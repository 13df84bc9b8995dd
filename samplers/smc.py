"""Adaptive tempered SMC (BlackJAX) on the model's full trace.

The target is tempered from the prior to the posterior,
``p_λ(trace) ∝ p(trace) · L(trace)^λ``, λ going 0 → 1, with the model's own
``log_prior`` and ``log_likelihood`` (of the markers of the decoded pose), so
at λ = 1 it is ``model.logdensity``.  Each stage (BlackJAX's
``adaptive_tempered_smc``):

1. the next λ is found by bisection so that the incremental weights
   ``L^(λ' − λ)`` keep an ESS of ``target_ess · N``;
2. the particles are resampled by their current weights and each takes
   ``num_mcmc_steps`` random-walk Metropolis steps targeting ``p_λ``; the
   Gaussian step is ``c · L_a z`` with ``L_a`` the Cholesky factor of the
   weighted covariance of the particles of the same activity a (so a child's
   step follows its parent's, as the narrow conditionals demand) and the
   multiplier ``c`` starting at ``step_scale`` (default 2.38 / √D) and
   adapted after each stage towards an acceptance rate of 0.234:
   ``c ← c · exp(4 (acceptance − 0.234))``;
3. the particles are reweighted by ``L^(λ' − λ)``.

Stages repeat until λ = 1; the last stage allowed (``max_stages``, or fewer
to keep within ``budget`` log-likelihood evaluations) jumps to λ = 1 whatever
the ESS.

**Initial particles from the prior, through the protocol.**  Every particle
keeps an activity (fixed throughout, like the APF's): ``activity=a`` gives all
of them a, ``activity=None`` splits them evenly over the activities, under a
uniform prior over activities, so resampling moves mass between activities as
the observation favours them.  The root latent is drawn around a uniformly
chosen training root latent of its activity with N(0, init_scale² I); every
node below is drawn from ``model.conditional`` given its parent (ancestral
sampling).  The initial weights correct the root proposal to the exact prior:
``w₀ ∝ p(trace) / q(trace)``.  For the H-GPLVM, whose root prior is a kernel
density over the training root latents, ``init_scale`` equal to its bandwidth
(0.5 by default) makes q the prior and w₀ uniform.

**Extra particle parameters** (``particle_parameters``, e.g. the 2D pelvis
offset) are flat under the model's prior, so there is nothing to draw them
from: each gets a reference N(initial, sd²) with the model's initial value and
sd, and SMC tempers ``p(x) · q(o)^(1−λ) · L^λ`` (:func:`tempering_fns`), the
reference at λ = 0 and ``model.logdensity`` at λ = 1.  The reference should be
at least as wide as the posterior of the parameter (the 2D pelvis offset's, 50
mm, is).

**Counting.**  Per stage BlackJAX evaluates the log-likelihood of every
particle ``num_mcmc_steps + 3`` times: once to choose λ, once to start the
random walk (its tempered log-density), once per Metropolis proposal and once
for the new weights.  ``logdensity_evaluations`` = N · (num_mcmc_steps + 3) ·
stages.

``info`` (one row per possible stage, ``max_stages`` rows; ``active`` marks
the stages that ran): the tempering λ reached, the ESS after reweighting, the
random walk's acceptance rate, and the running log-evidence estimate
log p(observation) (conditional on the activity when one is fixed).

BlackJAX is an optional dependency: ``pip install 'hgp-ppl[smc]'``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import resampling
from .base import Result, Sampler, expected_pose, extra_parameters, frame_keys

LOG_2PI = float(np.log(2 * np.pi))
TARGET_ACCEPTANCE = 0.234
ADAPTATION_RATE = 4.0  # step multiplier *= exp(rate · (acceptance − target)), the exponent clipped to ±2


def _blackjax():
    try:
        import blackjax.mcmc.random_walk
        import blackjax.smc.ess
        import blackjax.smc.solver
        import blackjax.smc.tempered
    except ImportError as e:
        raise ImportError(
            "the 'smc' sampler needs BlackJAX: pip install 'hgp-ppl[smc]' (or pip install blackjax)"
        ) from e
    return blackjax


@dataclass(frozen=True)
class SMCConfig:
    num_particles: int = 200
    num_mcmc_steps: int = 5
    target_ess: float = 0.5
    activity: int | None = None  # None: every activity, particles split evenly
    init_scale: float = 0.5  # std of the root proposal around the training root latents
    step_scale: float | None = None  # initial random-walk multiplier of the particle covariance's
    #                                  Cholesky factor; default 2.38 / sqrt(D), then adapted
    max_stages: int = 50
    budget: int | None = None  # at most this many log-likelihood evaluations (caps the stages)
    resampling: str = "systematic"

    def stage_cap(self) -> int:
        """The most stages a run may take: ``max_stages``, or fewer to fit ``budget``."""
        per_stage = self.num_particles * (self.num_mcmc_steps + 3)
        if self.budget is None:
            return self.max_stages
        if self.budget < per_stage:
            raise ValueError(
                f"budget {self.budget} is less than one stage: {self.num_particles} particles × "
                f"({self.num_mcmc_steps} MCMC steps + 3) = {per_stage} log-likelihood evaluations")
        return min(self.max_stages, self.budget // per_stage)


class SMCState(NamedTuple):
    particles: dict  # trace PyTree, leading axis N
    weights: jax.Array  # (N,) normalised
    tempering: jax.Array  # λ
    log_evidence: jax.Array  # running estimate of log p(observation)
    stage: jax.Array  # int32: stages run so far
    step_scale: jax.Array  # random-walk multiplier, adapted to the acceptance rate
    observation: Any


class SMCInfo(NamedTuple):
    tempering: jax.Array  # λ after the stage
    ess: jax.Array  # ESS of the weights after the stage
    acceptance: jax.Array  # mean random-walk acceptance rate
    step_scale: jax.Array  # the random-walk multiplier used
    log_evidence: jax.Array  # running log-evidence after the stage
    active: jax.Array  # bool: the stage ran (False: λ had reached 1)


def logprior_fn(model):
    """log p(trace): the model's ``log_prior``."""
    return model.log_prior


def loglikelihood_fn(model, observation):
    """log p(observation | trace): decode, markers, the model's ``log_likelihood``."""
    def loglik(trace):
        return model.log_likelihood(model.markers(model.decode(trace)), observation, trace)

    return loglik


def _gauss_logpdf(x, mean, sd):
    return -0.5 * jnp.sum(((x - mean) / sd) ** 2 + 2 * jnp.log(sd) + LOG_2PI)


def tempering_fns(model, observation):
    """The (log-prior, log-likelihood) pair SMC tempers between; their sum is
    ``model.logdensity``.

    Without extra particle parameters they are :func:`logprior_fn` and
    :func:`loglikelihood_fn`.  The model's prior leaves extra parameters (the
    2D pelvis offset) flat, so there is nothing to draw them from: each gets a
    reference N(initial, sd²) from ``particle_parameters``, added to the prior
    and taken off the likelihood, so the tempered target is
    ``p(x) · q(o)^(1−λ) · L^λ``, the reference at λ = 0 and the model at λ = 1."""
    prior, lik = logprior_fn(model), loglikelihood_fn(model, observation)
    extras = extra_parameters(model, observation)
    if not extras:
        return prior, lik

    def reference(trace):
        return sum(_gauss_logpdf(trace[k], start, sd) for k, (start, sd) in extras.items())

    return (lambda t: prior(t) + reference(t)), (lambda t: lik(t) - reference(t))


def _finite(x):
    return jnp.where(jnp.isfinite(x), x, -1e30)


def make(model, config: SMCConfig | None = None, **options) -> Sampler:
    """Adaptive tempered SMC for ``model`` (see :class:`SMCConfig` for the options)."""
    _blackjax()
    from blackjax.mcmc import random_walk
    from blackjax.smc import ess as ess_lib
    from blackjax.smc import solver, tempered

    config = config or SMCConfig(**options)
    names = tuple(model.node_names)
    dims = tuple(int(model.latent_dim(n)) for n in names)
    D = sum(dims)
    N, K = int(config.num_particles), int(config.num_mcmc_steps)
    A = len(model.activities)
    if config.activity is not None and not 0 <= int(config.activity) < A:
        raise ValueError(f"activity {config.activity} out of range: the model has {A} activities")
    if not 0 < config.target_ess < 1:
        raise ValueError(f"target_ess must lie in (0, 1), got {config.target_ess}")
    if config.max_stages < 1 or K < 1:
        raise ValueError("max_stages and num_mcmc_steps must be at least 1")
    max_stages = config.stage_cap()
    acts = tuple(range(A)) if config.activity is None else (int(config.activity),)
    if N < len(acts):
        raise ValueError(f"{N} particles for {len(acts)} activities")
    sizes = [N // len(acts) + (g < N % len(acts)) for g in range(len(acts))]
    particle_act = jnp.asarray(np.concatenate([np.full(n, a) for a, n in zip(acts, sizes)]), jnp.int32)
    # log prior(activity) - log q(activity): uniform prior over the activities
    # searched, q = the share of particles given to each.
    log_act_ratio = jnp.asarray(np.concatenate(
        [np.full(n, np.log(1.0 / len(acts)) - np.log(n / N)) for n in sizes]))
    step_scale = config.step_scale if config.step_scale is not None else 2.38 / np.sqrt(D)
    s2 = float(config.init_scale) ** 2
    resample = resampling.SCHEMES[config.resampling]

    root = model.root
    root_X, root_act = (np.asarray(v) for v in model.root_training_latents())
    counts = np.array([np.sum(root_act == a) for a in range(A)])
    if np.any(counts[list(acts)] == 0):
        raise ValueError("an activity searched has no training root latents")
    n_max = counts.max()
    X_by_act = np.zeros((A, n_max, root_X.shape[1]), root_X.dtype)
    mask_by_act = np.zeros((A, n_max), bool)
    for a in range(A):
        rows = root_X[root_act == a]
        X_by_act[a, :len(rows)], mask_by_act[a, :len(rows)] = rows, True
    X_by_act, mask_by_act = jnp.asarray(X_by_act), jnp.asarray(mask_by_act)
    counts = jnp.asarray(counts)

    def continuous(trace):
        """The trace's continuous entries, in order: the nodes, then extra parameters."""
        return names + tuple(sorted(k for k in trace if k not in names and k != "activity"))

    def flat(particles):
        """(N, ...) particles -> (N, D) with every continuous entry, in ``continuous`` order."""
        n = particles["activity"].shape[0]
        return jnp.concatenate([particles[k].reshape(n, -1) for k in continuous(particles)], -1)

    def unflat(v, template):
        """(D,) -> a move shaped like the one-particle trace ``template`` (activity 0)."""
        out, start = {}, 0
        for k in continuous(template):
            size = int(np.prod(jnp.shape(template[k])))
            out[k] = v[start:start + size].reshape(jnp.shape(template[k]))
            start += size
        out["activity"] = jnp.zeros_like(template["activity"])
        return out

    # ------------------------------------------------------------ initial particles

    def draw(key, a, extras):
        """One ancestral draw with the root around a training root latent, extra
        parameters from their reference; and log q."""
        k_pick, k_root, k_nodes, k_extra = jax.random.split(key, 4)
        i = jax.random.randint(k_pick, (), 0, counts[a])
        x = X_by_act[a, i] + jnp.sqrt(s2) * jax.random.normal(k_root, X_by_act.shape[-1:])
        d2 = jnp.sum((x - X_by_act[a]) ** 2, -1)
        lq_root = jax.scipy.special.logsumexp(
            jnp.where(mask_by_act[a], -0.5 * d2 / s2, -jnp.inf)) - jnp.log(counts[a]) \
            - 0.5 * x.shape[0] * (LOG_2PI + jnp.log(s2))
        trace, lq = {root: x, "activity": a}, lq_root
        for n, k in zip(names[1:], jax.random.split(k_nodes, max(len(names) - 1, 1))):
            mu, var = model.conditional(n, trace[model.parent(n)], a)
            z = mu + jnp.sqrt(var) * jax.random.normal(k, mu.shape)
            lq = lq - 0.5 * jnp.sum((z - mu) ** 2 / var + jnp.log(var) + LOG_2PI)
            trace[n] = z
        for (k, (start, sd)), kk in zip(extras.items(), jax.random.split(k_extra, max(len(extras), 1))):
            o = start + sd * jax.random.normal(kk, jnp.shape(start))
            lq = lq + _gauss_logpdf(o, start, sd)
            trace[k] = o
        return trace, lq

    def init(rng_key, observation) -> SMCState:
        extras = extra_parameters(model, observation)
        log_prior, _ = tempering_fns(model, observation)
        traces, lq = jax.vmap(lambda k, a: draw(k, a, extras))(jax.random.split(rng_key, N), particle_act)
        logw = _finite(jax.vmap(log_prior)(traces) - lq + log_act_ratio)
        lse = jax.scipy.special.logsumexp(logw)
        w = jnp.exp(logw - lse)
        return SMCState(traces, w, jnp.asarray(0.0), lse - jnp.log(N), jnp.asarray(0, jnp.int32),
                        jnp.asarray(step_scale, w.dtype), observation)

    # ------------------------------------------------------------ one stage

    def proposal_factors(particles, w):
        """Per activity, the Cholesky factor of the weighted particle covariance, (A, D, D)."""
        x = flat(particles)
        onehot = (particles["activity"][:, None] == jnp.arange(A)[None]).astype(x.dtype) * w[:, None]
        tot = jnp.maximum(onehot.sum(0), 1e-30)  # (A,)
        mean = onehot.T @ x / tot[:, None]  # (A, D)
        xc = x[None] - mean[:, None]  # (A, N, D)
        cov = jnp.einsum("an,and,ane->ade", onehot.T / tot[:, None], xc, xc)
        d = x.shape[-1]
        jitter = 1e-6 * jnp.trace(cov, axis1=1, axis2=2)[:, None, None] / d + 1e-10
        return jnp.linalg.cholesky(cov + jitter * jnp.eye(d))

    def rw_step(rng_key, state, logdensity, factor):
        def random_step(key, position):
            eps = factor[position["activity"]] @ jax.random.normal(key, factor.shape[-1:], factor.dtype)
            return unflat(eps, position)

        return random_walk.build_additive_step()(rng_key, state, logdensity, random_step)

    def stage(rng_key, state: SMCState):
        log_prior, raw = tempering_fns(model, state.observation)

        def loglik(trace):
            return _finite(raw(trace))

        lam = state.tempering
        max_delta = 1.0 - lam
        delta = ess_lib.ess_solver(jax.vmap(loglik), state.particles, config.target_ess, max_delta,
                                   solver.dichotomy)
        delta = jnp.clip(jnp.nan_to_num(delta, nan=max_delta), 0.0, max_delta)
        delta = jnp.where(state.stage >= max_stages - 1, max_delta, delta)
        kernel = tempered.build_kernel(log_prior, loglik, rw_step, random_walk.init, resample)
        ts = tempered.TemperedSMCState(state.particles, state.weights, lam)
        params = {"factor": (state.step_scale * proposal_factors(state.particles, state.weights))[None]}
        target = jnp.where(delta >= max_delta, 1.0, lam + delta)  # exactly 1 at the end
        new, info = kernel(rng_key, ts, K, target, params)
        log_z = state.log_evidence + info.log_likelihood_increment
        ess = 1.0 / jnp.sum(new.weights**2)
        acc = jnp.mean(info.update_info.acceptance_rate)
        scale = state.step_scale * jnp.exp(jnp.clip(ADAPTATION_RATE * (acc - TARGET_ACCEPTANCE), -2.0, 2.0))
        out = SMCState(new.particles, new.weights, jnp.asarray(new.tempering_param, lam.dtype), log_z,
                       state.stage + 1, scale, state.observation)
        return out, SMCInfo(out.tempering, ess, acc, state.step_scale, log_z, jnp.asarray(True))

    def idle(state: SMCState):
        nan = jnp.asarray(jnp.nan, state.weights.dtype)
        return state, SMCInfo(state.tempering, 1.0 / jnp.sum(state.weights**2), nan, state.step_scale,
                              state.log_evidence, jnp.asarray(False))

    def step(rng_key, state: SMCState):
        """One tempering stage (a no-op, ``active=False``, once λ = 1)."""
        return jax.lax.cond(state.tempering < 1.0, lambda s: stage(rng_key, s), idle, state)

    def run(rng_key, observation) -> Result:
        k0, k1 = jax.random.split(rng_key)
        state = init(k0, observation)
        _, blank = jax.eval_shape(idle, state)
        infos = jax.tree.map(lambda s: jnp.zeros((max_stages,) + s.shape, s.dtype), blank)
        infos = infos._replace(acceptance=infos.acceptance + jnp.nan)

        def cond(carry):
            s, _ = carry
            return (s.tempering < 1.0) & (s.stage < max_stages)

        def body(carry):
            s, rows = carry
            i = s.stage
            s, info = stage(jax.random.fold_in(k1, i), s)
            rows = jax.tree.map(lambda buf, v: buf.at[i].set(v), rows, info)
            return s, rows

        state, infos = jax.lax.while_loop(cond, body, (state, infos))
        poses = jax.vmap(model.decode)(state.particles)
        evals = state.stage * N * (K + 3)
        return Result(state.particles, state.weights, poses, expected_pose(poses, state.weights), infos,
                      evals.astype(jnp.int32))

    batched = jax.jit(jax.vmap(run))

    def run_frames(rng_keys, observations) -> Result:
        """``run`` vmapped over frames.  ``rng_keys``: one key per frame, or a
        single key, split into one per frame."""
        return batched(frame_keys(rng_keys, jax.tree.leaves(observations)[0].shape[0]), observations)

    return Sampler("smc", jax.jit(init), jax.jit(step), jax.jit(run), run_frames)
