"""The annealed particle filter with hierarchical back-off and crossover (§4).

One frame, N particles, R annealing layers:

1. Initial particles: root latents from the hierarchy's ``sample_roots``
   (for the H-GPLVM: an activity uniformly, then one of its training root
   latents uniformly, each particle keeping its activity) perturbed with N(0, Σ);
   free parameters (the 2D pelvis offset) from N(0, sd²).
2. Layer r weighs each particle by the observation likelihood of the pose it
   describes: the latents of the nodes being searched (the *frontier*) are
   descended through the conditional means to the leaves and the pose.
3. β_r is found by bisection so that the survival rate, ESS(w^β) / N, equals
   α_r; the particles are resampled in proportion to w^β_r (``resample_fn``).
4. Back-off: the search descends one level (``schedule``).  For every node
   newly searched, each resampled particle takes the node's conditional mean
   given its (new) parent, dispersed with Σ_r (``disperse_fn``); then
   **crossover** (``crossover_fn``): each such node's N new latents are
   permuted across particles, so particle n combines child latents of
   different parents.  Nodes still searched (back-off has stopped: leaves,
   or a node above a subtree with no observed markers) keep their latent,
   dispersed with Σ_r.
5. After the last layer, the final weights are w^β_R, normalised.

A particle whose log-likelihood is not finite (NaN, ±inf) gets weight 0.  If
no particle of a layer has a finite log-likelihood (an observation the model
cannot weigh, e.g. a point at 1e30 mm), the layer falls back to **equal
weights** rather than NaN, and says so in its info
(``APFInfo.no_finite_likelihood``); :func:`hgp_ppl.estimate.estimate` warns,
naming the frames.

The options (:class:`APFConfig`) are checked when the sampler is configured:
a bad value is a ValueError saying what was expected.

Σ_r is Σ rescaled by the survival rates (Deutscher & Reid): with
``noise="cumulative"`` (default) Σ_r = Σ · α_0 ··· α_r, with ``noise="layer"``
Σ_r = Σ · α_r.  Back-off never goes below a node the hierarchy does not mark
``searchable`` for the observation (one of its children moves only missing
markers, §4.2, §5.3) unless ``respect_missing=False``.  Free parameters are
dispersed at every layer with their sd rescaled like Σ: sd · √(Σ_r / Σ).

Three layers, as in BlackJAX: :func:`init`, :func:`build_kernel` (the
configuration and the pluggable operators, one signature each:
``resample_fn(rng_key, weights, num) -> indices``, ``crossover_fn(rng_key,
latents (N, q)) -> latents``, ``disperse_fn(rng_key, values, sd) -> values``) and
:func:`make`.  The model is an argument of the compiled functions, so one
compilation serves every model of the same shapes.  On a target without a
hierarchy the APF runs on :func:`samplers.base.flat_hierarchy` of it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from . import _checks, base, resampling, sharding

NOISE_SCHEDULES = ("cumulative", "layer")


@dataclass(frozen=True)
class APFConfig:
    """The APF's options, checked when the config is built (ValueError saying what was expected).

    ``num_particles``: N; ``num_layers``: R; ``survival_rate``: α_r, one value or
    one per layer, in (0, 1]; ``sigma``: Σ = sigma · I, the dispersion variance in
    every latent space; ``schedule``: the tree depth searched at each layer (None:
    one level down per layer, :meth:`depths`); ``resampling``: a scheme of
    :mod:`samplers.resampling`; ``noise``: ``"cumulative"`` or ``"layer"`` (how
    Σ_r follows the survival rates, :meth:`noise_variances`); ``respect_missing``:
    back off only below ``searchable`` nodes; ``crossover``: permute new child
    latents across particles; ``bisection_steps``: halvings of the search for β."""

    num_particles: int = 100
    num_layers: int = 10
    survival_rate: float | tuple[float, ...] = 0.5  # α_r, one value or one per layer
    sigma: float = 0.25  # Σ = sigma · I in every latent space (a variance)
    schedule: tuple[int, ...] | None = None  # tree depth searched at each layer
    resampling: str = "systematic"
    noise: str = "cumulative"  # or "layer"
    respect_missing: bool = True
    crossover: bool = True
    bisection_steps: int = 30  # bisection in log β over [1e-9, 1e9]: 30 halvings leave it within 4e-8 (relative)

    def __post_init__(self):
        """Check every option (ValueError saying what was expected) and normalise
        lists to tuples and NumPy scalars to Python ones (the config is hashable)."""
        def put(name, value):
            object.__setattr__(self, name, value)

        put("num_particles", _checks.integer("num_particles", self.num_particles, minimum=1))
        put("num_layers", _checks.integer("num_layers", self.num_layers, minimum=1))
        rate = self.survival_rate
        if isinstance(rate, (list, tuple, np.ndarray)):
            rates = tuple(_checks.real(f"survival_rate[{i}]", a, above=0, at_most=1) for i, a in enumerate(rate))
            if len(rates) not in (1, self.num_layers):
                raise ValueError(f"survival_rate has {len(rates)} entries for {self.num_layers} layers: "
                                 "expected one value or one per layer")
            put("survival_rate", rates)
        else:
            put("survival_rate", _checks.real("survival_rate", rate, above=0, at_most=1))
        put("sigma", _checks.real("sigma", self.sigma, above=0))
        if self.schedule is not None:
            if not isinstance(self.schedule, (list, tuple, np.ndarray)):
                raise ValueError(f"schedule must be a sequence of tree depths, one per layer, got {self.schedule!r}")
            sched = tuple(_checks.integer(f"schedule[{i}]", d, minimum=0) for i, d in enumerate(self.schedule))
            if len(sched) != self.num_layers:
                raise ValueError(f"schedule has {len(sched)} entries for {self.num_layers} layers")
            put("schedule", sched)
        _checks.choice("resampling", self.resampling, resampling.SCHEMES)
        _checks.choice("noise", self.noise, NOISE_SCHEDULES)
        put("bisection_steps", _checks.integer("bisection_steps", self.bisection_steps, minimum=1))

    def survival_rates(self) -> np.ndarray:
        """α_r for every layer: (R,) floats (one value broadcast to every layer)."""
        return np.broadcast_to(np.asarray(self.survival_rate, dtype=float), (self.num_layers,))

    def depths(self, num_levels: int) -> np.ndarray:
        """Depth searched at each layer: by default one level down per layer,
        starting at the roots, then staying at the leaves."""
        if self.schedule is not None:
            if len(self.schedule) != self.num_layers:
                raise ValueError(f"schedule has {len(self.schedule)} entries for {self.num_layers} layers")
            return np.asarray(self.schedule, dtype=np.int32)
        return np.minimum(np.arange(self.num_layers), num_levels - 1).astype(np.int32)

    def noise_variances(self) -> np.ndarray:
        """Σ_r: the dispersion variance applied after layer r (into layer r + 1)."""
        a = self.survival_rates()
        if self.noise == "cumulative":
            return self.sigma * np.cumprod(a)
        if self.noise == "layer":
            return self.sigma * a
        raise ValueError(f"noise must be 'cumulative' or 'layer', got {self.noise!r}")


class APFState(NamedTuple):
    """The APF between layers.

    ``particles``: the position PyTree with a leading particle axis N;
    ``components``: (N,) int32, each particle's mixture component (activity);
    ``layer``: int32, the layer about to be weighed; ``observation``: the frame's observation."""

    particles: dict  # position PyTree, leading axis N
    components: jax.Array  # (N,) int32: each particle's mixture component (activity)
    layer: jax.Array  # int32: the layer about to be weighed
    observation: object


class APFInfo(NamedTuple):
    """One layer's diagnostics.

    ``beta``: β_r, the exponent found by bisection; ``ess``: the ESS of w^β_r;
    ``survival``: ESS / N; ``frontier``: (num_nodes,) bool, the nodes searched at
    this layer; ``noise``: Σ_r, the dispersion variance applied after the layer;
    ``no_finite_likelihood``: bool, no particle's likelihood was finite (the
    weights fell back to equal)."""

    beta: jax.Array
    ess: jax.Array
    survival: jax.Array
    frontier: jax.Array  # (num_nodes,) bool: the nodes searched at this layer
    noise: jax.Array  # Σ_r applied after this layer
    no_finite_likelihood: jax.Array  # bool: no particle's likelihood was finite; the weights fell back to equal


jax.export.register_namedtuple_serialization(APFInfo, serialized_name="samplers.apf.APFInfo")  # samplers.sharding


# ---------------------------------------------------------------- operators


def permute(rng_key, latents):
    """Crossover by sampling without replacement: the N latents of a node, permuted
    (uniformly at random: :func:`random_permutation`)."""
    return latents[random_permutation(rng_key, latents.shape[0])]


def random_permutation(rng_key, n: int):
    """A uniformly random permutation of ``range(n)`` (int32 indices).

    The ranks of n random keys, found by comparing every pair: O(n²) work
    that vectorises, where a sort (what ``jax.random.permutation`` does) runs
    element by element on CPU and was the largest cost of a layer.  Each key
    is 32 random bits with its low bits replaced by the index, so keys are
    distinct (ties broken by index) and one comparison per pair decides.  The
    ranks are themselves the permutation: the inverse of a uniformly random
    permutation is one too, and inverting cost a second O(n²) pass."""
    low = max(1, (n - 1).bit_length())
    if low > 16:  # keep at least 16 random bits above the index
        return jax.random.permutation(rng_key, n).astype(jnp.int32)
    i = jnp.arange(n, dtype=jnp.uint32)
    u = (jax.random.bits(rng_key, (n,), jnp.uint32) & jnp.uint32(~((1 << low) - 1) & 0xFFFFFFFF)) | i
    return jnp.sum(u[None, :] < u[:, None], axis=1, dtype=jnp.int32)


def no_crossover(rng_key, latents):
    """The crossover that does nothing: ``latents`` (N, q) as they are (``crossover=False``)."""
    return latents


def gaussian(rng_key, values, sd):
    """Dispersion: values + sd · N(0, I) (values: an array or a PyTree of them)."""
    flat, unravel = ravel_pytree(values)  # one draw for the whole PyTree: a draw costs more than its size
    return unravel(flat + sd * jax.random.normal(rng_key, flat.shape, flat.dtype))


def _shape_groups(shapes: dict) -> list:
    """The nodes of ``shapes`` (node -> shape) grouped by shape, in first-seen order."""
    groups: dict = {}
    for node, shape in shapes.items():
        groups.setdefault(tuple(shape), []).append(node)
    return list(groups.values())


def _crossover_keys(rng_key, shapes: dict) -> list:
    """One key per node of ``shapes`` (node -> shape), a group of equal shapes at a time."""
    return [jax.random.split(jax.random.fold_in(rng_key, g), len(nodes))
            for g, nodes in enumerate(_shape_groups(shapes))]


def _crossover_level(crossover, keys: list, latents: dict) -> dict:
    """``crossover`` applied to every node of ``latents`` with its own key
    (:func:`_crossover_keys`), vmapped over the nodes of equal shape (one
    call, e.g. one sort, per shape)."""
    out = {}
    for group, nodes in zip(keys, _shape_groups({n: jnp.shape(v) for n, v in latents.items()})):
        crossed = jax.vmap(crossover)(group, jnp.stack([latents[n] for n in nodes]))
        out.update({n: crossed[i] for i, n in enumerate(nodes)})
    return out


def layer_keys(h, rng_key, num_particles: int) -> dict:
    """Every key one layer's back-off draws with, derived from the layer's key.

    They depend on nothing else, so :func:`run` derives those of all layers
    before its loop over layers: on CPU each derivation is a small loop of
    its own, and inside the loop they were a fifth of a layer's time."""
    k_res, k_noise, k_perm = jax.random.split(rng_key, 3)
    free = h.free_parameters
    return {
        "resample": k_res,
        "disperse": [jax.random.fold_in(k_noise, depth) for depth in range(len(h.levels))],
        "crossover": [None] + [_crossover_keys(jax.random.fold_in(k_perm, depth),
                                               {n: (num_particles, h.latent_dim(n)) for n in level})
                               for depth, level in enumerate(h.levels) if depth],
        "free": jax.random.split(jax.random.fold_in(k_noise, len(h.nodes)), max(1, len(free))),
    }


def _shifted(loglik):
    """``loglik`` less its largest finite value, -inf where it is not finite
    (0 everywhere when none is), and whether none is finite."""
    finite = jnp.isfinite(loglik)
    none = ~jnp.any(finite)
    top = jnp.max(jnp.where(finite, loglik, -jnp.inf))
    ll = jnp.where(finite, loglik - jnp.where(none, 0.0, top), -jnp.inf)
    return jnp.where(none, 0.0, ll), none


def tempered_weights(loglik, beta):
    """Normalised weights ∝ exp(β · loglik), 0 where ``loglik`` is not finite,
    and whether no particle's was finite (then the weights are equal, not NaN)."""
    ll, none = _shifted(loglik)
    lw = jnp.where(jnp.isfinite(ll), beta * ll, -jnp.inf)
    w = jnp.exp(lw - jax.scipy.special.logsumexp(lw))
    return w, none


def bisect_beta(loglik, target_survival, steps: int = 60):
    """β such that ESS(exp(β · loglik)) / N ≈ target (ESS falls as β grows).

    Bisection in log β over [1e-9, 1e9]; if even the largest β keeps the
    survival rate above the target (all weights equal), that β is returned.
    Particles whose log-likelihood is not finite have weight 0; if none is
    finite the weights are equal whatever β (see :func:`tempered_weights`).
    """
    n = loglik.shape[0]
    ll, _ = _shifted(loglik)

    def survival(log_beta):
        lw = jnp.where(jnp.isfinite(ll), jnp.exp(log_beta) * ll, -jnp.inf)
        ess = jnp.exp(2 * jax.scipy.special.logsumexp(lw) - jax.scipy.special.logsumexp(2 * lw))
        return ess / n

    def body(_, bounds):
        lo, hi = bounds
        mid = 0.5 * (lo + hi)
        too_many = survival(mid) > target_survival  # survival still high: β can grow
        return jnp.where(too_many, mid, lo), jnp.where(too_many, hi, mid)

    lo, hi = jax.lax.fori_loop(0, steps, body, (jnp.log(1e-9), jnp.log(1e9)))
    return jnp.exp(0.5 * (lo + hi))


# ---------------------------------------------------------------- layer 1: init


def init(rng_key, model, observation, config: APFConfig) -> APFState:
    """Initial particles: root draws, every node below the first layer's
    frontier at its conditional mean given its parent (a state is always
    descended below the frontier it is weighed at), free parameters from
    N(0, sd²)."""
    h = base.as_hierarchy(model)
    N = config.num_particles
    _, k_noise = jax.random.split(rng_key)
    k_free = jax.random.fold_in(k_noise, 1)  # free parameters: a key of their own
    roots, comps = h.sample_roots(rng_key, N, jnp.sqrt(config.sigma))
    particles = {n: jnp.zeros((N, h.latent_dim(n))) for n in h.nodes[1:]}
    particles[h.nodes[0]] = roots
    free = h.free_parameters
    for key, (name, sd) in zip(jax.random.split(k_free, max(1, len(free))), free.items()):
        particles[name] = gaussian(key, jnp.zeros(N), sd)
    in_f = frontier(h, config.depths(len(h.levels))[0], can_back_off(h, observation, config))
    return APFState(descend(h, particles, comps, in_f), comps, jnp.asarray(0, jnp.int32), observation)


def frontier(h, d, can) -> dict:
    """Per node: is it searched at tree depth ``d``?  Reached from the root,
    stopping at depth ``d``, at a leaf, or at a node below which the search may
    not go (``can``: :func:`can_back_off`)."""
    depth = {n: k for k, level in enumerate(h.levels) for n in level}
    reached = {h.nodes[0]: jnp.asarray(True)}
    in_f = {}
    for n in h.nodes:
        r = reached[n]
        stop = (depth[n] >= d) | (not h.children(n)) | ~can[n]
        in_f[n] = r & stop
        for c in h.children(n):
            reached[c] = r & ~stop
    return in_f


def can_back_off(h, observation, config: APFConfig) -> dict:
    """Per node: may the search descend below it?  (``searchable``, or always
    with ``respect_missing=False``.)"""
    if not config.respect_missing:
        return {n: jnp.asarray(True) for n in h.nodes}
    return h.searchable(observation)


def below(h, in_f) -> dict:
    """Per node: is it strictly below the frontier ``in_f``?"""
    under = {h.nodes[0]: jnp.asarray(False)}
    for n in h.nodes[1:]:
        p = h.parent(n)
        under[n] = under[p] | in_f[p]
    return under


def descend(h, particles, comps, in_f) -> dict:
    """``particles`` with every node below the frontier ``in_f`` set to its
    conditional mean given its (descended) parent, top-down."""
    under = below(h, in_f)
    return h.walk(particles, comps, lambda node, mean, var, pos, c: (jnp.where(under[node], mean, pos[node]), c),
                  None, batched=True)[0]


# ---------------------------------------------------------------- layer 2: the kernel


@dataclass(frozen=True)
class Kernel:
    """One APF layer, configured (hashable: a static argument of the compiled search)."""

    config: APFConfig
    resample: Callable = field(default=resampling.systematic)
    crossover: Callable = field(default=permute)
    disperse: Callable = field(default=gaussian)

    def weigh(self, state: APFState, model):
        """The layer's frontier, the descended particles, their weights w^β, β,
        and whether no particle's likelihood was finite (then w is equal)."""
        h = base.as_hierarchy(model)
        cfg = self.config
        can = can_back_off(h, state.observation, cfg)
        depths = jnp.asarray(cfg.depths(len(h.levels)))
        in_f = frontier(h, depths[state.layer], can)
        # The particles are already descended below this layer's frontier
        # (by init, or by back_off into it): no walk here.
        eff = state.particles
        ll = jax.vmap(lambda x, c: base.component(model, c).log_likelihood(x, state.observation))(
            base.positions_of(h, eff), state.components)
        alphas = jnp.asarray(cfg.survival_rates())
        beta = bisect_beta(ll, alphas[state.layer], cfg.bisection_steps)
        w, none = tempered_weights(ll, beta)
        return can, in_f, eff, w, beta, none

    def __call__(self, rng_key, state: APFState, model):
        """Weigh layer ``state.layer``, resample, and back off into the next layer."""
        return self.back_off(rng_key, state, model, self.weigh(state, model))

    def back_off(self, rng_key, state: APFState, model, weighed, keys: dict | None = None, work=None):
        """Resample the particles of ``state`` by ``weighed`` (what :meth:`weigh`
        returned for it) and back off into the next layer.  ``keys``: the
        layer's :func:`layer_keys` of ``rng_key``, if derived already.
        ``work``: :func:`level_work` for this layer, to skip the levels that
        need no conditional means or no crossover (the result is the same)."""
        h = base.as_hierarchy(model)
        cfg = self.config
        N, R = cfg.num_particles, cfg.num_layers
        names = h.nodes
        root = names[0]
        keys = layer_keys(h, rng_key, N) if keys is None else keys
        can, in_f, eff, w, beta, none = weighed
        ess = 1.0 / jnp.sum(w**2)
        idx = self.resample(keys["resample"], w, N)
        chosen = jax.tree.map(lambda v: v[idx], eff)
        comps = state.components[idx]
        depths = jnp.asarray(cfg.depths(len(h.levels)))
        nxt = frontier(h, depths[jnp.minimum(state.layer + 1, R - 1)], can)
        under = below(h, nxt)
        var = jnp.asarray(cfg.noise_variances())[state.layer]
        sd = jnp.sqrt(var)
        crossover = self.crossover if cfg.crossover else no_crossover

        # Level by level, top-down: the root is dispersed where it is searched;
        # every node below it, newly searched, starts from its conditional mean
        # given its parent's new latent, is dispersed and crossed over; a node
        # still searched keeps its latent, dispersed.  One dispersion and one
        # (node-batched) crossover per level: random draws are the costly part
        # of a layer on CPU, and each call is one.
        new = dict(chosen)
        for depth, level in enumerate(h.levels):
            if depth == 0:
                start = {root: chosen[root]}
                fresh = {root: jnp.asarray(False)}
            else:
                def means(level=level):
                    return {node: jax.vmap(h.conditional, in_axes=(None, 0, 0))(node, new[h.parent(node)], comps)[0]
                            for node in level}

                # Where no node of the level can be newly searched or below the
                # next frontier, its means are not used: the stand-in is never read.
                start_mean = means() if work is None else jax.lax.cond(
                    work[0][depth], means, lambda level=level: {n: chosen[n] for n in level})
                fresh, start = {}, {}
                for node in level:
                    fresh[node] = nxt[node] & ~in_f[node]
                    start[node] = jnp.where(fresh[node], start_mean[node], chosen[node])
            moved = self.disperse(keys["disperse"][depth], start, sd)
            if not depth:
                crossed = moved
            elif work is None:
                crossed = _crossover_level(crossover, keys["crossover"][depth], moved)
            else:  # crossed latents are used only where a node is newly searched
                crossed = jax.lax.cond(work[1][depth],
                                       lambda d=depth, m=moved: _crossover_level(crossover, keys["crossover"][d], m),
                                       lambda m=moved: m)
            for node in level:
                kept = nxt[node] & in_f[node]
                # tree.map: a flat hierarchy's one node is a whole position PyTree
                new[node] = jax.tree.map(
                    lambda x, m, c, f=nxt[node] & fresh[node], k=kept: jnp.where(f, x, jnp.where(k, m, c)),
                    crossed[node], moved[node], chosen[node])
                if depth:  # below the next frontier: the conditional mean given the new parent
                    new[node] = jnp.where(under[node], start_mean[node], new[node])
        free = h.free_parameters
        for key, (name, free_sd) in zip(keys["free"], free.items()):
            new[name] = self.disperse(key, chosen[name], free_sd * jnp.sqrt(var / cfg.sigma))
        info = APFInfo(beta, ess, ess / N, jnp.stack([in_f[n] for n in names]), var, none)
        return APFState(new, comps, state.layer + 1, state.observation), info


def build_kernel(config: APFConfig | None = None, *, resample_fn: Callable | None = None,
                 crossover_fn: Callable | None = None, disperse_fn: Callable | None = None,
                 **options) -> Kernel:
    """The APF's layer kernel ``kernel(rng_key, state, model) -> (state, info)``.

    The operators (see the module docstring) default to the scheme named by
    ``config.resampling``, :func:`permute` (``config.crossover=False`` turns
    crossover off) and :func:`gaussian`."""
    config = config or APFConfig(**options)  # bad values fail here (APFConfig checks them), not inside jit
    if resample_fn is None:
        resample_fn = resampling.scheme(config.resampling)
    return Kernel(config, resample_fn, crossover_fn or permute, disperse_fn or gaussian)


def level_work(config: APFConfig, num_levels: int, layer, blocked) -> tuple:
    """Which tree levels backing off from ``layer`` can need work at: (conditional
    means (num_levels,) bool, crossover (num_levels,) bool).

    A node is newly searched only at a depth between this layer's and the next
    layer's frontier depths, and below the next frontier only deeper than it,
    or anywhere when a node of some frame may not be searched below
    (``blocked``: a frontier may then stop higher).  With the default schedule
    most levels of most layers need neither, and ``lax.cond`` on these flags
    skips them; computed from the (unbatched) layer index and a flag over all
    frames, the flags keep ``cond`` a branch under vmap over frames."""
    depths = jnp.asarray(config.depths(num_levels))
    cur, nxt = depths[layer], depths[jnp.minimum(layer + 1, config.num_layers - 1)]
    t = jnp.arange(num_levels)
    cross = (t <= nxt) & ((t > cur) | (nxt < cur))
    return cross | (t > nxt) | blocked, cross


def blocked_anywhere(h, observations, config: APFConfig, batched: bool = False):
    """Whether any node of any frame may not be searched below (a bool)."""
    def one(o):
        return ~jnp.all(jnp.stack([jnp.asarray(v) for v in can_back_off(h, o, config).values()]))

    return jnp.any(jax.vmap(one)(observations)) if batched else one(observations)


def run(kernel: Kernel, model, rng_key, observation, blocked=None) -> base.Result:
    """The whole search for one frame.

    One loop over the R layers, each weighed, and backed off from unless it
    is the last (a ``lax.cond`` on the layer, which stays a branch under
    vmap over frames): the likelihood is compiled once, where weighing the
    last layer after the loop compiled a second copy of it.  ``blocked``:
    :func:`blocked_anywhere` over all the frames searched together (default:
    this frame's), for :func:`level_work`."""
    cfg = kernel.config
    R, N = cfg.num_layers, cfg.num_particles
    k0, k1 = jax.random.split(rng_key)
    state = init(k0, model, observation, cfg)
    h = base.as_hierarchy(model)
    names = h.nodes
    per_layer = jnp.concatenate([jax.random.split(k1, R - 1), k1[None]])  # the last layer draws nothing
    keys = jax.vmap(lambda k: layer_keys(h, k, N))(per_layer)
    noise_dtype = jnp.asarray(cfg.noise_variances()).dtype
    if blocked is None:
        blocked = blocked_anywhere(h, observation, cfg)

    def layer(carry, xs):
        state, _ = carry
        k, r = xs
        weighed = kernel.weigh(state, model)
        _, in_f, _, w, beta, none = weighed

        def last(_):
            ess = 1.0 / jnp.sum(w**2)
            return state, APFInfo(beta, ess, ess / N, jnp.stack([in_f[n] for n in names]),
                                  jnp.asarray(0.0, noise_dtype), none)

        work = level_work(cfg, len(h.levels), r, blocked)
        new, info = jax.lax.cond(r < R - 1, lambda _: kernel.back_off(None, state, model, weighed, k, work), last,
                                 None)
        return (new, w), info

    w0 = jnp.full((N,), 1.0 / N)
    (state, w), info = jax.lax.scan(layer, (state, w0), (keys, jnp.arange(R)))
    eff = base.positions_of(h, state.particles)
    poses = base.decode_particles(model, eff, state.components)
    return base.Result(eff, w, poses, base.expected_pose(poses, w), info,
                       jnp.asarray(N * R, jnp.int32), state.components)


# ---------------------------------------------------------------- compiled entry points (model as argument)


@partial(jax.jit, static_argnums=0)
@base.counted("apf.run")
def _run(kernel, model, rng_key, observation):
    model = base.resolve(model)
    return run(kernel, model, rng_key, observation)


@sharding.shard_frames  # jitted; the frames split over every device (samplers/sharding.py)
@base.counted("apf.run_frames")
def _run_frames(kernel, model, rng_keys, observations):
    model = base.resolve(model)
    blocked = blocked_anywhere(base.as_hierarchy(model), observations, kernel.config, batched=True)
    return jax.vmap(lambda k, o: run(kernel, model, k, o, blocked))(rng_keys, observations)


@partial(jax.jit, static_argnums=0)
def _init(config, model, rng_key, observation):
    return init(rng_key, base.resolve(model), observation, config)


@partial(jax.jit, static_argnums=0)
def _step(kernel, model, rng_key, state):
    return kernel(rng_key, state, base.resolve(model))


# ---------------------------------------------------------------- layer 3: the sampler


def make(model, config: APFConfig | None = None, *, resample_fn: Callable | None = None,
         crossover_fn: Callable | None = None, disperse_fn: Callable | None = None, **options) -> base.Sampler:
    """The APF for ``model`` (see :class:`APFConfig` for the options, :func:`build_kernel` for the operators)."""
    kernel = build_kernel(config, resample_fn=resample_fn, crossover_fn=crossover_fn, disperse_fn=disperse_fn,
                          **options)
    cfg = kernel.config
    model = base.as_argument(model)

    def run_frames(rng_keys, observations):
        return _run_frames(kernel, model, base.frame_keys(rng_keys, base.num_frames(observations)), observations)

    return base.Sampler(
        "apf",
        lambda rng_key, observation: _init(cfg, model, rng_key, observation),
        lambda rng_key, state: _step(kernel, model, rng_key, state),
        lambda rng_key, observation: _run(kernel, model, rng_key, observation),
        run_frames,
    )


def budget_options(model, *, particles=None, layers=None) -> dict:
    """The APF spends particles × layers evaluations: its own two options."""
    out = {}
    if particles is not None:
        out["num_particles"] = int(particles)
    if layers is not None:
        out["num_layers"] = int(layers)
    return out


def describe_budget(model, options: dict) -> str:
    """particles × layers = evaluations per frame."""
    n, r = int(options.get("num_particles", 100)), int(options.get("num_layers", 10))
    return f"{n} particles × {r} layers = {n * r} evaluations per frame"


make.budget_options = budget_options
make.describe_budget = describe_budget
