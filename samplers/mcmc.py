"""Gradient-based MCMC (BlackJAX) on a target: NUTS (``"nuts"``) and MALA (``"mala"``).

**Chains.**  For each mixture component of the target
(:func:`samplers.base.components`: for the H-GPLVM, one per activity)
``num_chains`` independent chains run on that component's
``log_prior + log_likelihood`` (:func:`samplers.base.logdensity` of
``base.component(target, a)``); ``activity=a`` runs only component a's.
A chain's position is the target's position flattened to a vector
(:class:`samplers.emcee.Layout`), and each chain starts at a draw from its
component's ``sample_prior``.  The K = ``num_chains`` × components chains are
one ``vmap``; each keeps its component throughout.

**NUTS.**  ``num_warmup`` steps of BlackJAX's ``window_adaptation`` (Stan's
warm-up: dual averaging of the step size towards ``target_acceptance``,
default 0.8, and a diagonal inverse mass matrix from the warm-up draws; below
20 warm-up steps only the step size is adapted), one adaptation per chain,
then ``num_samples`` NUTS steps with the adapted step size and mass matrix
frozen.  Each NUTS step builds a trajectory of at most
``2**max_num_doublings − 1`` leapfrog steps.

**MALA.**  ``num_warmup`` MALA steps in which the step size h (BlackJAX's
convention: the proposal is ``x + h ∇log p(x) + √(2h) ε``) is adapted per
chain by a Robbins–Monro multiplicative rule towards ``target_acceptance``
(default 0.574): ``log h ← log h + (α_t − 0.574) / √(t + 1)``, α_t the step's
acceptance probability; then h is frozen for the ``num_samples`` draws.

**Counting** (``logdensity_evaluations``, exact): every call of the
log-density-and-gradient counts once.  Per chain: **1** at the start (the
initial position's log-density and gradient, in ``init``), then for NUTS
``num_integration_steps`` of every step, warm-up included (one gradient per
leapfrog step: BlackJAX caches the gradient at the current state, so a step
costs exactly its trajectory's integration steps), and for MALA **1** per
step (the proposal's; the current state's is kept).  A step that did not run
(budget, below) costs 0.  ``info.integration_steps`` has each step's cost, so
``logdensity_evaluations = K + Σ info.integration_steps``.  This counts the
algorithm's calls: under ``vmap`` XLA runs a batched ``while_loop`` until its
longest chain is done (and both sides of a masked step), so the arithmetic
done can be larger.

**Budget** (``budget``: the most log-density-and-gradient evaluations per
frame).  Each of the K chains gets ``budget // K``, and a step runs only if
the chain's count so far plus the step's worst case (NUTS:
``2**max_num_doublings − 1``; MALA: 1) fits in that share; otherwise the chain
stands still for that step and every later one (``info.active`` is False,
the draw repeats the last position).  So a run never exceeds the budget.  A
budget smaller than one step of every chain (K · (1 + worst case)) is a
:class:`samplers.base.BudgetError`.  ``make.budget_options`` (APF's particles
× layers, default 100 × 10 = 1000) chooses 2 chains per component (1 if 2 do
not fit) and as many steps as fit in the *worst* case (NUTS with
``max_num_doublings=4``, at most 15 leapfrog steps a step), half of them
warm-up: the budget never has to stop a chain, and NUTS usually spends less
than the budget.

**Non-finite log-densities** become -1e30, a proposal whose position,
log-density or gradient is not finite is rejected (the chain stays), and a
non-finite gradient at the start is set to 0: a chain never returns a NaN
position.

**Result.**  ``particles``: every chain's ``num_samples`` draws after
warm-up, pooled, in the order (chain, draw): particle ``k · S + s`` is draw
s of chain k (S = ``num_samples``), and chain k belongs to component group
``k // num_chains``; so ``x.reshape(K, S, ...)`` gives ArviZ's (chain, draw)
layout.  Weights are equal (1/N, N = K · S); ``components`` is each draw's
chain's component.  ``info`` (:class:`MCMCInfo`) has one row per step
(``num_warmup + num_samples`` rows, warm-up first, ``info.warmup`` marks
them) and one column per chain: acceptance rate, step size used, divergence
(NUTS), integration steps (the evaluations spent), the chain's log-density
after the step, and ``active``.

Randomness comes only from the JAX key: the same key gives the same result.
Everything is inside JAX (``lax.scan`` over steps, ``vmap`` over chains;
``window_adaptation`` is a ``lax.scan`` too, so it vmaps), so ``run`` is
jitted and ``run_frames`` runs the F frames' K chains as one ``vmap`` of F·K
chains (the same numbers as ``run`` per frame, up to float32 rounding),
split over the devices by :func:`samplers.sharding.shard_frames`.  The
model's log-density is one jitted function of the target
(``_flat_logdensity``), so the loops trace, differentiate and batch it once.

Three layers: :func:`init`, :func:`build_kernel` (one sampling step of every
chain with its current step size and mass matrix) and :func:`make_nuts` /
:func:`make_mala` (:func:`make` with ``kind``).  BlackJAX is an optional
dependency: ``pip install 'hgp-ppl[smc]'``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import _checks, base, sharding
from .emcee import Layout

KINDS = ("nuts", "mala")
FLOOR = -1e30  # the log-density given to a position whose log-density is not finite
DEFAULTS = {  # per kind: initial step size, target acceptance, max_num_doublings
    "nuts": {"step_size": 1.0, "target_acceptance": 0.8, "max_num_doublings": 6},
    "mala": {"step_size": 0.01, "target_acceptance": 0.574, "max_num_doublings": None},
}
BUDGET_CHAINS = 2  # chains per component that budget_options asks for (1 if 2 do not fit)
BUDGET_DOUBLINGS = 4  # NUTS's max_num_doublings under budget_options: at most 15 leapfrog steps a step


def _blackjax():
    try:
        import blackjax
        import blackjax.adaptation.window_adaptation
        import blackjax.mcmc.hmc
        import blackjax.mcmc.mala
        import blackjax.mcmc.nuts
    except ImportError as e:
        raise ImportError(
            "the 'nuts' and 'mala' samplers need BlackJAX: pip install 'hgp-ppl[smc]' (or pip install blackjax)"
        ) from e
    return blackjax


@dataclass(frozen=True)
class MCMCConfig:
    """The options of the NUTS and MALA samplers, checked when the config is
    built (ValueError saying what was expected); ``None`` fills in the kind's default.

    ``kind``: ``"nuts"`` or ``"mala"``; ``num_chains``: chains per component;
    ``num_warmup``: adaptation steps per chain (not kept); ``num_samples``: draws
    per chain after warm-up; ``activity``: one component's chains only (None:
    every component); ``step_size``: the initial step size (NUTS 1.0, MALA 0.01);
    ``target_acceptance``: what the warm-up adapts towards (NUTS 0.8, MALA 0.574);
    ``max_num_doublings``: NUTS only (default 6), at most ``2**d - 1`` leapfrog
    steps a step; ``budget``: at most this many log-density-and-gradient
    evaluations per frame (None: no budget)."""

    kind: str = "nuts"  # "nuts" or "mala"
    num_chains: int = 4  # chains per component
    num_warmup: int = 100  # adaptation steps per chain (not kept)
    num_samples: int = 100  # draws per chain after warm-up (kept)
    activity: int | None = None  # None: every component, num_chains chains each
    step_size: float | None = None  # initial step size: NUTS 1.0, MALA 0.01 (then adapted in warm-up)
    target_acceptance: float | None = None  # NUTS 0.8, MALA 0.574
    max_num_doublings: int | None = None  # NUTS only (default 6): at most 2**d - 1 leapfrog steps a step
    budget: int | None = None  # at most this many log-density-and-gradient evaluations per frame

    def __post_init__(self):
        """Check every option (ValueError saying what was expected) and fill
        in the kind's defaults."""
        def put(name, value):
            object.__setattr__(self, name, value)

        _checks.choice("kind", self.kind, KINDS)
        defaults = DEFAULTS[self.kind]
        put("num_chains", _checks.integer("num_chains", self.num_chains, minimum=1))
        put("num_warmup", _checks.integer("num_warmup", self.num_warmup, minimum=0))
        put("num_samples", _checks.integer("num_samples", self.num_samples, minimum=1))
        if self.activity is not None:
            put("activity", _checks.integer("activity", self.activity, minimum=0))
        step = defaults["step_size"] if self.step_size is None else self.step_size
        put("step_size", _checks.real("step_size", step, above=0))
        acc = defaults["target_acceptance"] if self.target_acceptance is None else self.target_acceptance
        put("target_acceptance", _checks.real("target_acceptance", acc, above=0, below=1))
        if self.kind == "mala":
            if self.max_num_doublings is not None:
                raise ValueError(f"max_num_doublings is a NUTS option; MALA takes one gradient step a step, "
                                 f"got max_num_doublings={self.max_num_doublings!r}")
        else:
            d = defaults["max_num_doublings"] if self.max_num_doublings is None else self.max_num_doublings
            put("max_num_doublings", _checks.integer("max_num_doublings", d, minimum=1, maximum=20))
        if self.budget is not None:
            put("budget", _checks.integer("budget", self.budget, minimum=1))

    @property
    def worst_step(self) -> int:
        """The most evaluations one step can spend."""
        return 2 ** self.max_num_doublings - 1 if self.kind == "nuts" else 1

    def num_groups(self, num_components: int) -> int:
        """How many components get chains: ``num_components``, or 1 with ``activity`` set."""
        return num_components if self.activity is None else 1

    def share(self, num_components: int) -> int | None:
        """Each chain's share of the budget (None: no budget)."""
        if self.budget is None:
            return None
        chains = self.num_chains * self.num_groups(num_components)
        share = self.budget // chains
        if share < 1 + self.worst_step:
            raise base.BudgetError(
                f"budget {self.budget} is less than one step of every chain: {chains} chains "
                f"({self.num_chains} per component × {self.num_groups(num_components)}) × (1 initial + up to "
                f"{self.worst_step} per {self.kind.upper()} step) = {chains * (1 + self.worst_step)} "
                "log-density-and-gradient evaluations")
        return share

    def validate(self, num_components: int) -> None:
        """What depends on the target: the activity and the budget's share per chain."""
        if self.activity is not None and not 0 <= int(self.activity) < num_components:
            raise ValueError(f"activity {self.activity} out of range: the target has {num_components} components")
        self.share(num_components)


class MCMCState(NamedTuple):
    """The K chains between steps.

    ``position``: (K, D), every chain's flattened position (:class:`samplers.emcee.Layout`);
    ``logdensity``: (K,); ``logdensity_grad``: (K, D); ``evaluations``: (K,) int32,
    log-density-and-gradient evaluations so far; ``components``: (K,) int32;
    ``step_size``: (K,), the step size a step uses; ``inverse_mass_matrix``: (K, D)
    diagonal (NUTS; ones, unused, for MALA); ``observation``: the frame's observation."""

    position: jax.Array  # (K, D): every chain's position, flattened (emcee.Layout)
    logdensity: jax.Array  # (K,)
    logdensity_grad: jax.Array  # (K, D)
    evaluations: jax.Array  # (K,) int32: log-density-and-gradient evaluations so far
    components: jax.Array  # (K,) int32
    step_size: jax.Array  # (K,): the step size a step uses
    inverse_mass_matrix: jax.Array  # (K, D) diagonal (NUTS; ones for MALA, unused)
    observation: Any


class MCMCInfo(NamedTuple):
    """Per-step diagnostics over T steps (warm-up included) of K chains.

    ``acceptance_rate``: (T, K), NUTS's mean acceptance over the trajectory or
    MALA's α (NaN: not run); ``step_size``: (T, K), the step size used;
    ``divergent``: (T, K) bool, NUTS divergence (MALA: False);
    ``integration_steps``: (T, K) int32, the evaluations the step spent (MALA: 1;
    0: not run); ``logdensity``: (T, K) after the step; ``active``: (T, K) bool,
    the step ran (False: the budget stopped the chain); ``warmup``: (T,) bool, a
    warm-up row (its draw is not kept)."""

    acceptance_rate: jax.Array  # (T, K): NUTS's mean acceptance over the trajectory; MALA's α (NaN: not run)
    step_size: jax.Array  # (T, K): the step size used
    divergent: jax.Array  # (T, K) bool: NUTS divergence (MALA: False)
    integration_steps: jax.Array  # (T, K) int32: evaluations the step spent (MALA: 1; 0: not run)
    logdensity: jax.Array  # (T, K): the chain's log-density after the step
    active: jax.Array  # (T, K) bool: the step ran (False: the budget stopped the chain)
    warmup: jax.Array  # (T,) bool: a warm-up row (its draw is not kept)


class _Chain(NamedTuple):
    """One chain's state inside the loops (BlackJAX's state fields, plus the count)."""

    position: jax.Array
    logdensity: jax.Array
    logdensity_grad: jax.Array
    evaluations: jax.Array


class _Step(NamedTuple):
    acceptance_rate: jax.Array
    step_size: jax.Array
    divergent: jax.Array
    integration_steps: jax.Array
    logdensity: jax.Array
    active: jax.Array


def _finite(x):
    return jnp.where(jnp.isfinite(x), x, FLOOR)


@jax.jit
def _flat_logdensity(target, component, observation, x):
    target = base.resolve(target)
    return _finite(base.logdensity(base.component(target, component), _layout(target).unflatten(x), observation))


def logdensity_fn(target, component, observation):
    """The chains' log-density: a flat vector -> ``logdensity(component(target, c), position, z)``,
    non-finite values replaced by -1e30.  It is one jitted function of the
    target, so the samplers' loops trace (and batch, differentiate) the
    model's log-density once, not once per loop and vmap level."""
    arg = base.as_argument(target)
    return lambda x: _flat_logdensity(arg, component, observation, x)


def _layout(target) -> Layout:
    return Layout.of(jax.eval_shape(base.component(target, 0).sample_prior, jax.random.PRNGKey(0)))


def _chain_components(config: MCMCConfig, num_components: int):
    acts = tuple(range(num_components)) if config.activity is None else (int(config.activity),)
    return jnp.asarray(np.repeat(np.asarray(acts, np.int32), config.num_chains))


# ---------------------------------------------------------------- layer 1: init


def init(rng_key, target, observation, config: MCMCConfig) -> MCMCState:
    """Each chain at a draw from its component's prior, with its log-density
    and gradient (one evaluation per chain)."""
    comps = _chain_components(config, base.num_components(target))
    K = comps.shape[0]
    lay = _layout(target)
    draws = jax.vmap(lambda k, c: base.component(target, c).sample_prior(k))(jax.random.split(rng_key, K), comps)
    x = lay.flatten(draws)
    ld, g = jax.vmap(lambda xi, c: jax.value_and_grad(logdensity_fn(target, c, observation))(xi))(x, comps)
    g = jnp.where(jnp.isfinite(g), g, 0.0)
    return MCMCState(x, ld, g, jnp.ones(K, jnp.int32), comps, jnp.full(K, config.step_size, x.dtype),
                     jnp.ones_like(x), observation)


# ---------------------------------------------------------------- layer 2: one step


def _mover(config: MCMCConfig, logdensity):
    """``move(key, chain, step_size, imm) -> ((x, ld, g), acceptance, divergent, evaluations)``:
    one BlackJAX step of one chain."""
    _blackjax()
    from blackjax.mcmc import hmc, mala, nuts

    if config.kind == "nuts":
        kernel = nuts.build_kernel()

        def move(key, chain, step_size, imm):
            new, info = kernel(key, hmc.HMCState(chain.position, chain.logdensity, chain.logdensity_grad),
                               logdensity, step_size, imm, max_num_doublings=config.max_num_doublings)
            return ((new.position, new.logdensity, new.logdensity_grad), info.acceptance_rate, info.is_divergent,
                    info.num_integration_steps)
    else:
        kernel = mala.build_kernel()

        def move(key, chain, step_size, imm):
            new, info = kernel(key, mala.MALAState(chain.position, chain.logdensity, chain.logdensity_grad),
                               logdensity, step_size)
            return (new.position, new.logdensity, new.logdensity_grad), info.acceptance_rate, False, 1

    return move


def _budgeted(config: MCMCConfig, share: int | None, logdensity):
    """``step(key, chain, step_size, imm) -> (chain, _Step)``: one step, run
    only if its worst case fits in the chain's ``share`` of the budget, a
    non-finite proposal rejected."""
    move = _mover(config, logdensity)
    worst = config.worst_step
    neutral = config.target_acceptance  # fed to the adaptation on a step that did not run

    def step(key, chain: _Chain, step_size, imm):
        dtype = chain.logdensity.dtype

        def go(_):
            (x, ld, g), acc, div, n = move(key, chain, step_size, imm)
            return (x, ld, g, jnp.nan_to_num(jnp.asarray(acc, dtype), nan=0.0), jnp.asarray(div, bool),
                    jnp.asarray(n, jnp.int32))

        def stay(_):
            return (chain.position, chain.logdensity, chain.logdensity_grad, jnp.asarray(neutral, dtype),
                    jnp.asarray(False), jnp.asarray(0, jnp.int32))

        # The chains are always vmapped, where a cond runs both branches and
        # selects: so the step runs, and is discarded where it may not.
        x, ld, g, acc, div, n = go(None)
        if share is None:
            active = jnp.asarray(True)
        else:
            active = chain.evaluations + worst <= share
            x, ld, g, acc, div, n = jax.tree.map(partial(jnp.where, active), (x, ld, g, acc, div, n), stay(None))
        ok = jnp.isfinite(ld) & jnp.all(jnp.isfinite(x)) & jnp.all(jnp.isfinite(g))
        new = _Chain(jnp.where(ok, x, chain.position), jnp.where(ok, ld, chain.logdensity),
                     jnp.where(ok, g, chain.logdensity_grad), chain.evaluations + n)
        return new, _Step(acc, jnp.asarray(step_size, dtype), div, n, new.logdensity, active)

    return step


def build_kernel(config: MCMCConfig, share: int | None = None):
    """``kernel(rng_key, state, target) -> (state, info)``: one step of every
    chain with its current step size and mass matrix (no adaptation), within
    ``share`` evaluations per chain (None: no budget).  ``info`` is one
    :class:`MCMCInfo` row (no leading step axis)."""
    _blackjax()

    def kernel(rng_key, state: MCMCState, target):
        K = state.position.shape[0]

        def one(key, x, ld, g, ev, c, h, imm):
            step = _budgeted(config, share, logdensity_fn(target, c, state.observation))
            return step(key, _Chain(x, ld, g, ev), h, imm)

        chains, info = jax.vmap(one)(jax.random.split(rng_key, K), state.position, state.logdensity,
                                     state.logdensity_grad, state.evaluations, state.components,
                                     state.step_size, state.inverse_mass_matrix)
        new = state._replace(position=chains.position, logdensity=chains.logdensity,
                             logdensity_grad=chains.logdensity_grad, evaluations=chains.evaluations)
        acc = jnp.where(info.active, info.acceptance_rate, jnp.nan)
        return new, MCMCInfo(acc, info.step_size, info.divergent, info.integration_steps, info.logdensity,
                             info.active, jnp.asarray(False))

    return kernel


class _Algorithm:
    """A BlackJAX algorithm for ``window_adaptation``: the budgeted step, and
    an ``init`` that returns the chain as ``init`` left it (no evaluation)."""

    def __init__(self, start: _Chain, step):
        self.start, self.step = start, step

    def init(self, position, logdensity_fn):
        return self.start

    def build_kernel(self, integrator=None):
        def kernel(rng_key, state, logdensity_fn, step_size, inverse_mass_matrix):
            return self.step(rng_key, state, step_size, inverse_mass_matrix)

        return kernel


def _warmup(config: MCMCConfig, step, logdensity, key, chain: _Chain, step_size, imm):
    """The adaptation: (chain, step size, inverse mass matrix, per-step _Step)."""
    W = config.num_warmup
    if config.kind == "nuts":
        import blackjax

        adapt = blackjax.window_adaptation(_Algorithm(chain, step), logdensity, is_mass_matrix_diagonal=True,
                                           initial_step_size=step_size,
                                           target_acceptance_rate=config.target_acceptance,
                                           adaptation_info_fn=lambda state, info, adaptation_state: info)
        (chain, params), info = adapt.run(key, chain.position, num_steps=W)
        h = jnp.asarray(params["step_size"], chain.logdensity.dtype)
        return chain, h, jnp.asarray(params["inverse_mass_matrix"], chain.position.dtype), info

    def one(carry, xs):
        c, log_h = carry
        k, t = xs
        c, info = step(k, c, jnp.exp(log_h), imm)
        rate = 1.0 / jnp.sqrt(t + 1.0)
        log_h = jnp.where(info.active, log_h + rate * (info.acceptance_rate - config.target_acceptance), log_h)
        return (c, log_h), info

    (chain, log_h), info = jax.lax.scan(one, (chain, jnp.log(step_size)),
                                        (jax.random.split(key, W), jnp.arange(W, dtype=chain.logdensity.dtype)))
    return chain, jnp.exp(log_h), imm, info


def _one_chain(config: MCMCConfig, share, target, observation, key, chain: _Chain, comp, step_size, imm):
    logdensity = logdensity_fn(target, comp, observation)
    step = _budgeted(config, share, logdensity)
    k_warm, k_draw = jax.random.split(key)
    rows = []
    if config.num_warmup:
        chain, step_size, imm, warm = _warmup(config, step, logdensity, k_warm, chain, step_size, imm)
        rows.append(warm)

    def one(c, k):
        c, info = step(k, c, step_size, imm)
        return c, (c.position, info)

    chain, (draws, info) = jax.lax.scan(one, chain, jax.random.split(k_draw, config.num_samples))
    rows.append(info)
    info = jax.tree.map(lambda *xs: jnp.concatenate(xs), *rows)
    return chain, step_size, imm, draws, info


def _start(config: MCMCConfig, target, rng_key, observation):
    """The chains' initial state and their keys for one frame."""
    k0, k1 = jax.random.split(rng_key)
    state = init(k0, target, observation, config)
    return state, jax.random.split(k1, state.position.shape[0])


def _chains(config: MCMCConfig, target, keys, state: MCMCState, observation, *, per_chain: bool):
    """Every chain's warm-up and draws: ``_one_chain`` vmapped over the chains
    of ``state`` (``observation``: one for all, or with ``per_chain`` one per chain)."""
    share = config.share(base.num_components(target))

    def chain_fn(key, x, ld, g, ev, c, h, imm, obs):
        return _one_chain(config, share, target, obs, key, _Chain(x, ld, g, ev), c, h, imm)

    chains, _, _, draws, info = jax.vmap(chain_fn, in_axes=(0,) * 8 + (0 if per_chain else None,))(
        keys, state.position, state.logdensity, state.logdensity_grad, state.evaluations, state.components,
        state.step_size, state.inverse_mass_matrix, observation)
    return chains.evaluations, draws, info


def _finish(config: MCMCConfig, target, state: MCMCState, evaluations, draws, info) -> base.Result:
    """One frame's result from its chains' counts (K,), draws (K, S, D) and info (K, T)."""
    lay = _layout(target)
    K, S = state.position.shape[0], config.num_samples
    info = jax.tree.map(lambda v: jnp.swapaxes(v, 0, 1), info)  # (T, K)
    T = info.active.shape[0]
    info = MCMCInfo(jnp.where(info.active, info.acceptance_rate, jnp.nan), info.step_size, info.divergent,
                    info.integration_steps, info.logdensity, info.active, jnp.arange(T) < config.num_warmup)
    particles = lay.unflatten(draws.reshape(K * S, -1))  # (chain, draw) order
    comps = jnp.repeat(state.components, S)
    poses = base.decode_particles(target, particles, comps)
    w = jnp.full(K * S, 1.0 / (K * S), poses.dtype)
    return base.Result(particles, w, poses, base.expected_pose(poses, w), info,
                       jnp.sum(evaluations).astype(jnp.int32), comps)


def run(config: MCMCConfig, target, rng_key, observation) -> base.Result:
    """Warm-up and draws of every chain, for one frame."""
    state, keys = _start(config, target, rng_key, observation)
    return _finish(config, target, state, *_chains(config, target, keys, state, observation, per_chain=False))


def run_frames(config: MCMCConfig, target, rng_keys, observations) -> base.Result:
    """``run`` for every frame, the F frames' K chains as one ``vmap`` of F·K
    chains (one level of batching, not two nested ones: tracing a vmap of
    NUTS's loops costs about as much again per level)."""
    states, keys = jax.vmap(lambda k, o: _start(config, target, k, o))(rng_keys, observations)
    F, K = keys.shape[:2]
    flat = lambda v: v.reshape((F * K,) + v.shape[2:])
    per_chain = jax.tree.map(lambda o: jnp.repeat(o, K, axis=0), observations)
    evaluations, draws, info = _chains(config, target, flat(keys), jax.tree.map(flat, states._replace(
        observation=None)), per_chain, per_chain=True)
    evaluations, draws, info = jax.tree.map(lambda v: v.reshape((F, K) + v.shape[1:]), (evaluations, draws, info))
    return jax.vmap(lambda s, e, d, i: _finish(config, target, s, e, d, i))(states, evaluations, draws, info)


@sharding.shard_frames  # jitted; the frames split over every device (samplers/sharding.py)
@base.counted("mcmc.run_frames")
def _run_frames(config, target, rng_keys, observations):
    return run_frames(config, base.resolve(target), rng_keys, observations)


@partial(jax.jit, static_argnums=0)
@base.counted("mcmc.run")
def _run(config, target, rng_key, observation):
    return run(config, base.resolve(target), rng_key, observation)


@partial(jax.jit, static_argnums=0)
def _init(config, target, rng_key, observation):
    return init(rng_key, base.resolve(target), observation, config)


@partial(jax.jit, static_argnums=0)
def _step(config, target, rng_key, state):
    target = base.resolve(target)
    return build_kernel(config, config.share(base.num_components(target)))(rng_key, state, target)


# ---------------------------------------------------------------- layer 3: the sampler


def make(model, config: MCMCConfig | None = None, **options) -> base.Sampler:
    """NUTS or MALA (``kind``) for the target ``model`` (see :class:`MCMCConfig` for the options)."""
    _blackjax()
    config = config or MCMCConfig(**options)
    config.validate(base.num_components(model))
    arg = base.as_argument(model)

    def run_frames(rng_keys, observations) -> base.Result:
        """``run`` vmapped over frames.  ``rng_keys``: one key per frame, or a
        single key, split into one per frame."""
        return _run_frames(config, arg, base.frame_keys(rng_keys, base.num_frames(observations)), observations)

    return base.Sampler(
        config.kind,
        lambda rng_key, observation: _init(config, arg, rng_key, observation),
        lambda rng_key, state: _step(config, arg, rng_key, state),
        lambda rng_key, observation: _run(config, arg, rng_key, observation),
        run_frames,
    )


def _make_kind(kind):
    def factory(model, config: MCMCConfig | None = None, **options) -> base.Sampler:
        if config is not None and config.kind != kind:
            raise ValueError(f"a {config.kind!r} config for the {kind!r} sampler")
        if "kind" in options and options["kind"] != kind:
            raise ValueError(f"kind {options['kind']!r} for the {kind!r} sampler")
        return make(model, config or MCMCConfig(**{**options, "kind": kind}))

    factory.__name__ = factory.__qualname__ = f"make_{kind}"
    factory.__doc__ = f"{kind.upper()} for the target ``model`` (:class:`MCMCConfig`, kind={kind!r})."

    def budget_options(model, *, particles=None, layers=None) -> dict:
        """The APF's particles × layers evaluations (default 100 × 10) as
        chains and steps whose worst case fits (see the module docstring)."""
        budget = int((particles or 100) * (layers or 10))
        groups = base.num_components(model)
        worst = 2 ** BUDGET_DOUBLINGS - 1 if kind == "nuts" else 1
        for chains in (BUDGET_CHAINS, 1):
            steps = (budget // (chains * groups) - 1) // worst
            if steps >= 1:
                break
        else:
            raise base.BudgetError(
                f"a budget of {budget} evaluations is less than one {kind.upper()} step of one chain per "
                f"component: {groups} components × (1 initial + up to {worst} per step) = {groups * (1 + worst)}")
        options = {"num_chains": chains, "num_warmup": steps // 2, "num_samples": steps - steps // 2,
                   "budget": budget}
        if kind == "nuts":
            options["max_num_doublings"] = BUDGET_DOUBLINGS
        return options

    def describe_budget(model, options: dict) -> str:
        """chains × components × (1 + warm-up + samples steps), each step up to its gradient evaluations."""
        config = MCMCConfig(**{**options, "kind": kind})
        groups = 1 if config.activity is not None else base.num_components(model)
        per_step = 2 ** (config.max_num_doublings or 6) - 1 if kind == "nuts" else 1
        steps = config.num_warmup + config.num_samples
        worst = config.num_chains * groups * (1 + steps * per_step)
        cap = f", capped at {config.budget}" if config.budget is not None else ""
        each = f"up to {per_step} evaluations each" if per_step > 1 else "1 evaluation each"
        return (f"{config.num_chains} chains × {groups} activities × (1 initial + {config.num_warmup} warm-up + "
                f"{config.num_samples} sampling steps, {each}) ≤ {min(worst, config.budget or worst)} "
                f"evaluations per frame{cap}")

    factory.budget_options = budget_options
    factory.describe_budget = describe_budget
    return factory


make_nuts = _make_kind("nuts")
make_mala = _make_kind("mala")
