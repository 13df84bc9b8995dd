"""Adaptive tempered SMC (BlackJAX) on a target.

The target is tempered from the prior to the posterior,
``p_λ(x) ∝ p(x) · L(x)^λ``, λ going 0 → 1, with the target's own
``log_prior`` and ``log_likelihood``, so at λ = 1 it is the target's
log-density.  Each stage (BlackJAX's ``adaptive_tempered_smc``):

1. the next λ is found by bisection so that the incremental weights
   ``L^(λ' − λ)`` keep an ESS of ``target_ess · N``;
2. the particles are resampled by their current weights and each takes
   ``num_mcmc_steps`` random-walk Metropolis steps targeting ``p_λ``; the
   Gaussian step is ``c · L_a z`` with ``L_a`` the Cholesky factor of the
   weighted covariance of the particles of the same mixture component a (so a
   child's step follows its parent's, as the narrow conditionals demand) and
   the multiplier ``c`` starting at ``step_scale`` (default 2.38 / √D) and
   adapted after each stage towards an acceptance rate of 0.234:
   ``c ← c · exp(4 (acceptance − 0.234))``;
3. the particles are reweighted by ``L^(λ' − λ)``.

Stages repeat until λ = 1; the last stage allowed (``max_stages``, or fewer
to keep within ``budget`` log-likelihood evaluations) jumps to λ = 1 whatever
the ESS.

**Initial particles are prior draws.**  For a mixture target (the H-GPLVM's
activities, :func:`samplers.base.components`) every particle keeps a
component (fixed throughout, like the APF's): ``activity=a`` gives all of them
a, ``activity=None`` splits them evenly over the components, under the
mixture's equal weights, so resampling moves mass between components as the
observation favours them.  Each particle is a draw from its component's
``sample_prior``; the initial weights correct the even split to the equal
mixture weights (uniform when the split is exact).

**Counting.**  Per stage BlackJAX evaluates the log-likelihood of every
particle ``num_mcmc_steps + 3`` times: once to choose λ, once to start the
random walk (its tempered log-density), once per Metropolis proposal and once
for the new weights.  ``logdensity_evaluations`` = N · (num_mcmc_steps + 3) ·
stages.

A particle whose log-likelihood is not finite is given a log-likelihood of
-1e30 (so it loses every comparison with a finite one); if none is finite,
the weights stay equal (an observation the model cannot weigh).

The options (:class:`SMCConfig`) are checked when it is built: a bad value
is a ValueError saying what was expected, a budget smaller than one stage a
:class:`samplers.base.BudgetError`.

``info`` (one row per possible stage, ``max_stages`` rows; ``active`` marks
the stages that ran): the tempering λ reached, the ESS after reweighting, the
random walk's acceptance rate, and the running log-evidence estimate
log p(observation) (conditional on the component when one is fixed).

Three layers: :func:`init`, :func:`build_kernel` (one stage) and :func:`make`;
the target is an argument of the compiled functions.  BlackJAX is an optional
dependency: ``pip install 'hgp-ppl[smc]'``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import _checks, base, resampling, sharding
from .emcee import Layout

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
    """The options of adaptive tempered SMC, checked when the config is built
    (ValueError saying what was expected; a budget smaller than one stage is a
    :class:`samplers.base.BudgetError`).

    ``num_particles``: N; ``num_mcmc_steps``: random-walk Metropolis steps per
    stage; ``target_ess``: the fraction of N the next λ keeps as ESS;
    ``activity``: one component's particles only (None: every component,
    particles split evenly); ``step_scale``: the initial random-walk multiplier
    (None: 2.38 / √D), then adapted; ``max_stages``: the most stages a run takes;
    ``budget``: at most this many log-likelihood evaluations (caps the stages,
    :meth:`stage_cap`); ``resampling``: a scheme of :mod:`samplers.resampling`."""

    num_particles: int = 200
    num_mcmc_steps: int = 5
    target_ess: float = 0.5
    activity: int | None = None  # None: every component, particles split evenly
    step_scale: float | None = None  # initial random-walk multiplier of the particle covariance's
    #                                  Cholesky factor; default 2.38 / sqrt(D), then adapted
    max_stages: int = 50
    budget: int | None = None  # at most this many log-likelihood evaluations (caps the stages)
    resampling: str = "systematic"

    def __post_init__(self):
        """Check every option (ValueError saying what was expected; a budget
        smaller than one stage is a :class:`samplers.base.BudgetError`)."""
        def put(name, value):
            object.__setattr__(self, name, value)

        put("num_particles", _checks.integer("num_particles", self.num_particles, minimum=1))
        put("num_mcmc_steps", _checks.integer("num_mcmc_steps", self.num_mcmc_steps, minimum=1))
        put("target_ess", _checks.real("target_ess", self.target_ess, above=0, below=1))
        if self.activity is not None:
            put("activity", _checks.integer("activity", self.activity, minimum=0))
        if self.step_scale is not None:
            put("step_scale", _checks.real("step_scale", self.step_scale, above=0))
        put("max_stages", _checks.integer("max_stages", self.max_stages, minimum=1))
        if self.budget is not None:
            put("budget", _checks.integer("budget", self.budget, minimum=1))
        _checks.choice("resampling", self.resampling, resampling.SCHEMES)
        self.stage_cap()

    def stage_cap(self) -> int:
        """The most stages a run may take: ``max_stages``, or fewer to fit ``budget``."""
        per_stage = self.num_particles * (self.num_mcmc_steps + 3)
        if self.budget is None:
            return self.max_stages
        if self.budget < per_stage:
            raise base.BudgetError(
                f"budget {self.budget} is less than one stage: {self.num_particles} particles × "
                f"({self.num_mcmc_steps} MCMC steps + 3) = {per_stage} log-likelihood evaluations")
        return min(self.max_stages, self.budget // per_stage)

    def validate(self, num_components: int) -> None:
        """What depends on the target: the activity and the particles per component."""
        if self.activity is not None and not 0 <= int(self.activity) < num_components:
            raise ValueError(f"activity {self.activity} out of range: the target has {num_components} components")
        groups = num_components if self.activity is None else 1
        if self.num_particles < groups:
            raise ValueError(f"{self.num_particles} particles for {groups} components")
        self.stage_cap()


class SMCState(NamedTuple):
    """The particles between stages.

    ``particles``: ``{"position": position PyTree (N, ...), "component": (N,) int32}``;
    ``weights``: (N,) normalised; ``tempering``: λ; ``log_evidence``: the running
    estimate of log p(observation); ``stage``: int32, stages run so far;
    ``step_scale``: the random-walk multiplier, adapted to the acceptance rate;
    ``observation``: the frame's observation."""

    particles: dict  # {"position": position PyTree (N, ...), "component": (N,) int32}
    weights: jax.Array  # (N,) normalised
    tempering: jax.Array  # λ
    log_evidence: jax.Array  # running estimate of log p(observation)
    stage: jax.Array  # int32: stages run so far
    step_scale: jax.Array  # random-walk multiplier, adapted to the acceptance rate
    observation: Any


class SMCInfo(NamedTuple):
    """One stage's diagnostics.

    ``tempering``: λ after the stage; ``ess``: the ESS of the weights after the
    stage; ``acceptance``: the mean random-walk acceptance rate; ``step_scale``: the
    multiplier used; ``log_evidence``: the running log-evidence after the stage;
    ``active``: bool, the stage ran (False: λ had reached 1)."""

    tempering: jax.Array  # λ after the stage
    ess: jax.Array  # ESS of the weights after the stage
    acceptance: jax.Array  # mean random-walk acceptance rate
    step_scale: jax.Array  # the random-walk multiplier used
    log_evidence: jax.Array  # running log-evidence after the stage
    active: jax.Array  # bool: the stage ran (False: λ had reached 1)


def _finite(x):
    return jnp.where(jnp.isfinite(x), x, -1e30)


def _split(config: SMCConfig, num_components: int):
    """Each particle's component, and log (mixture weight / share of particles)."""
    acts = tuple(range(num_components)) if config.activity is None else (int(config.activity),)
    N = config.num_particles
    sizes = [N // len(acts) + (g < N % len(acts)) for g in range(len(acts))]
    comps = np.concatenate([np.full(n, a) for a, n in zip(acts, sizes)]).astype(np.int32)
    ratio = np.concatenate([np.full(n, np.log(1.0 / len(acts)) - np.log(n / N)) for n in sizes])
    return jnp.asarray(comps), jnp.asarray(ratio)


def tempering_fns(target, observation):
    """The (log-prior, log-likelihood) pair SMC tempers between, as functions of
    an SMC particle ``{"position", "component"}``; their sum is the component's log-density."""

    def log_prior(p):
        return base.component(target, p["component"]).log_prior(p["position"])

    def log_lik(p):
        return _finite(base.component(target, p["component"]).log_likelihood(p["position"], observation))

    return log_prior, log_lik


# ---------------------------------------------------------------- layer 1: init


def init(rng_key, target, observation, config: SMCConfig) -> SMCState:
    """Prior draws, each particle in its component."""
    comps, ratio = _split(config, base.num_components(target))
    N = config.num_particles
    positions = jax.vmap(lambda k, c: base.component(target, c).sample_prior(k))(jax.random.split(rng_key, N),
                                                                                  comps)
    logw = _finite(ratio)
    lse = jax.scipy.special.logsumexp(logw)
    w = jnp.exp(logw - lse)
    D = Layout.of(jax.tree.map(lambda v: v[0], positions)).size
    scale = config.step_scale if config.step_scale is not None else 2.38 / np.sqrt(D)
    return SMCState({"position": positions, "component": comps}, w, jnp.asarray(0.0), lse - jnp.log(N),
                    jnp.asarray(0, jnp.int32), jnp.asarray(scale, w.dtype), observation)


# ---------------------------------------------------------------- layer 2: one stage


def build_kernel(config: SMCConfig):
    """``kernel(rng_key, state, target) -> (state, info)``: one tempering stage
    (a no-op, ``active=False``, once λ = 1)."""
    _blackjax()
    from blackjax.mcmc import random_walk
    from blackjax.smc import ess as ess_lib
    from blackjax.smc import solver, tempered

    K = int(config.num_mcmc_steps)
    max_stages = config.stage_cap()
    resample = resampling.scheme(config.resampling)

    def proposal_factors(particles, w, lay, A):
        """Per component, the Cholesky factor of the weighted particle covariance, (A, D, D)."""
        x = lay.flatten(particles["position"])
        onehot = (particles["component"][:, None] == jnp.arange(A)[None]).astype(x.dtype) * w[:, None]
        tot = jnp.maximum(onehot.sum(0), 1e-30)  # (A,)
        mean = onehot.T @ x / tot[:, None]  # (A, D)
        xc = x[None] - mean[:, None]  # (A, N, D)
        cov = jnp.einsum("an,and,ane->ade", onehot.T / tot[:, None], xc, xc)
        d = x.shape[-1]
        jitter = 1e-6 * jnp.trace(cov, axis1=1, axis2=2)[:, None, None] / d + 1e-10
        return jnp.linalg.cholesky(cov + jitter * jnp.eye(d))

    def stage(rng_key, state: SMCState, target):
        lay = Layout.of(jax.tree.map(lambda v: v[0], state.particles["position"]))
        A = base.num_components(target)
        log_prior, loglik = tempering_fns(target, state.observation)

        def rw_step(key, rw_state, logdensity, factor):
            def random_step(k, particle):
                eps = factor[particle["component"]] @ jax.random.normal(k, factor.shape[-1:], factor.dtype)
                return {"position": lay.unflatten(eps), "component": jnp.zeros_like(particle["component"])}

            return random_walk.build_additive_step()(key, rw_state, logdensity, random_step)

        lam = state.tempering
        max_delta = 1.0 - lam
        delta = ess_lib.ess_solver(jax.vmap(loglik), state.particles, config.target_ess, max_delta,
                                   solver.dichotomy)
        delta = jnp.clip(jnp.nan_to_num(delta, nan=max_delta), 0.0, max_delta)
        delta = jnp.where(state.stage >= max_stages - 1, max_delta, delta)
        kernel = tempered.build_kernel(log_prior, loglik, rw_step, random_walk.init, resample)
        ts = tempered.TemperedSMCState(state.particles, state.weights, lam)
        params = {"factor": (state.step_scale * proposal_factors(state.particles, state.weights, lay, A))[None]}
        target_lam = jnp.where(delta >= max_delta, 1.0, lam + delta)  # exactly 1 at the end
        new, info = kernel(rng_key, ts, K, target_lam, params)
        # Renormalised: where every particle's log-likelihood is the floor of
        # _finite (none finite), BlackJAX's logsumexp loses log N to round-off.
        weights = new.weights / jnp.sum(new.weights)
        new = new._replace(weights=weights)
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

    def kernel(rng_key, state: SMCState, target):
        return jax.lax.cond(state.tempering < 1.0, lambda s: stage(rng_key, s, target), idle, state)

    kernel.stage = stage
    kernel.idle = idle
    kernel.max_stages = max_stages
    return kernel


def run(config: SMCConfig, target, rng_key, observation) -> base.Result:
    """The whole tempering for one frame."""
    kernel = build_kernel(config)
    max_stages = kernel.max_stages
    k0, k1 = jax.random.split(rng_key)
    state = init(k0, target, observation, config)
    _, blank = jax.eval_shape(kernel.idle, state)
    infos = jax.tree.map(lambda s: jnp.zeros((max_stages,) + s.shape, s.dtype), blank)
    infos = infos._replace(acceptance=infos.acceptance + jnp.nan)

    def cond(carry):
        s, _ = carry
        return (s.tempering < 1.0) & (s.stage < max_stages)

    def body(carry):
        s, rows = carry
        i = s.stage
        s, info = kernel.stage(jax.random.fold_in(k1, i), s, target)
        rows = jax.tree.map(lambda buf, v: buf.at[i].set(v), rows, info)
        return s, rows

    state, infos = jax.lax.while_loop(cond, body, (state, infos))
    positions, comps = state.particles["position"], state.particles["component"]
    poses = base.decode_particles(target, positions, comps)
    evals = state.stage * config.num_particles * (config.num_mcmc_steps + 3)
    return base.Result(positions, state.weights, poses, base.expected_pose(poses, state.weights), infos,
                       evals.astype(jnp.int32), comps)


@sharding.shard_frames  # jitted; the frames split over every device (samplers/sharding.py)
@base.counted("smc.run_frames")
def _run_frames(config, target, rng_keys, observations):
    target = base.resolve(target)
    return jax.vmap(lambda k, o: run(config, target, k, o))(rng_keys, observations)


@partial(jax.jit, static_argnums=0)
def _run(config, target, rng_key, observation):
    return run(config, base.resolve(target), rng_key, observation)


@partial(jax.jit, static_argnums=0)
def _init(config, target, rng_key, observation):
    return init(rng_key, base.resolve(target), observation, config)


@partial(jax.jit, static_argnums=0)
def _step(config, target, rng_key, state):
    return build_kernel(config)(rng_key, state, base.resolve(target))


# ---------------------------------------------------------------- layer 3: the sampler


def make(model, config: SMCConfig | None = None, **options) -> base.Sampler:
    """Adaptive tempered SMC for the target ``model`` (see :class:`SMCConfig` for the options)."""
    _blackjax()
    config = config or SMCConfig(**options)
    config.validate(base.num_components(model))
    arg = base.as_argument(model)

    def run_frames(rng_keys, observations) -> base.Result:
        """``run`` vmapped over frames.  ``rng_keys``: one key per frame, or a
        single key, split into one per frame."""
        return _run_frames(config, arg, base.frame_keys(rng_keys, base.num_frames(observations)), observations)

    return base.Sampler(
        "smc",
        lambda rng_key, observation: _init(config, arg, rng_key, observation),
        lambda rng_key, state: _step(config, arg, rng_key, state),
        lambda rng_key, observation: _run(config, arg, rng_key, observation),
        run_frames,
    )


def budget_options(model, *, particles=None, layers=None) -> dict:
    """The APF's particles × layers evaluations: as many particles, and that budget."""
    n = particles or 100  # the APF's default, so every sampler's default budget is the same
    return {"num_particles": int(n), "budget": int(n * (layers or 10))}


def describe_budget(model, options: dict) -> str:
    """particles, MCMC steps per stage, and the stages that fit in the budget."""
    config = SMCConfig(**options)
    per_stage = config.num_particles * (config.num_mcmc_steps + 3)
    cap = config.stage_cap()
    limit = (f"≤ {config.budget} evaluations per frame" if config.budget is not None
             else "no budget: as many stages as tempering takes")
    return (f"{config.num_particles} particles; each tempering stage costs {config.num_particles} × "
            f"({config.num_mcmc_steps} MCMC steps + 3) = {per_stage}, at most {cap} stage{'s' * (cap != 1)}: {limit}")


make.budget_options = budget_options
make.describe_budget = describe_budget
