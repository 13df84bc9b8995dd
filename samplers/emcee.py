"""emcee's affine-invariant ensemble sampler on a target.

For each mixture component of the target (:func:`samplers.base.components`:
for the H-GPLVM, one per activity) one ensemble of ``num_walkers`` walkers
runs on that component's ``log_prior + log_likelihood``; a walker is the
position flattened to a vector (:class:`Layout`), and the log-density is
evaluated as one jitted ``vmap`` over walkers, handed to
``emcee.EnsembleSampler(..., vectorize=True)``.

- Walkers start at draws from the component's prior (``sample_prior``).
- With ``activity=None`` every component gets an ensemble (the budget split
  evenly), and the final walkers are pooled with equal weights.  Pooling does
  not weigh components by their evidence: each gets its share of walkers
  whatever the observation says.
- Randomness comes only from the JAX key handed to ``init``/``step``/``run``:
  each emcee iteration gets a ``numpy.random.RandomState`` seeded from its key
  (emcee 3 draws from a ``RandomState``; nothing draws from NumPy's global
  generator), so the same key gives the same result.  ``seed`` is folded into
  the keys (two seeds, two streams from one key).
- ``logdensity_evaluations`` counts the rows actually passed to the
  log-density: ``walkers · (steps + 1)``, the one extra being the initial
  ensemble, whose log-densities every emcee run needs.

emcee runs in NumPy between log-density calls, so ``init``, ``step`` and
``run`` are host functions, not JAX functions: they cannot be jitted or
vmapped, and ``run_frames`` loops over frames.  The log-density they call is
compiled once for every target of the same shapes (the target is an argument).

Three layers: :func:`init`, :func:`build_kernel` and :func:`make`.
"""

from __future__ import annotations

import weakref
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import _checks, base

# ---------------------------------------------------------------- flat positions


class Layout(NamedTuple):
    """How a position PyTree maps to a flat vector (hashable: static under jit)."""

    treedef: Any
    shapes: tuple[tuple[int, ...], ...]

    @classmethod
    def of(cls, position) -> Layout:
        """The layout of ``position``'s PyTree structure and leaf shapes."""
        leaves, treedef = jax.tree.flatten(position)
        return cls(treedef, tuple(tuple(int(d) for d in jnp.shape(v)) for v in leaves))

    @property
    def size(self) -> int:
        """D, the length of the flat vector: the total number of entries of every leaf."""
        return int(sum(np.prod(s, dtype=int) for s in self.shapes))

    def flatten(self, position):
        """A position (leading axes allowed) -> (..., D)."""
        leaves = self.treedef.flatten_up_to(position)
        lead = jnp.shape(leaves[0])[:jnp.ndim(leaves[0]) - len(self.shapes[0])]
        return jnp.concatenate([jnp.reshape(v, lead + (-1,)) for v in leaves], axis=-1)

    def unflatten(self, vector, *, xp=jnp):
        """(..., D) -> a position with those leading axes."""
        vector = xp.asarray(vector)
        if vector.shape[-1] != self.size:
            raise ValueError(f"a {vector.shape[-1]}-D vector for a {self.size}-D position")
        lead, leaves, start = vector.shape[:-1], [], 0
        for shape in self.shapes:
            n = int(np.prod(shape, dtype=int))
            leaves.append(vector[..., start:start + n].reshape(lead + shape))
            start += n
        return jax.tree.unflatten(self.treedef, leaves)


_LAYOUTS: dict = {}
_LAYOUTS_BY_OBJECT = weakref.WeakKeyDictionary()


def layout(target) -> Layout:
    """The flat layout of ``target``'s positions (from one prior draw's shapes).

    Finding it traces ``sample_prior`` (the whole tree walk), so it is cached:
    for a PyTree target by its structure and leaf shapes (all a layout depends
    on), for any other object by the object itself."""
    leaves, treedef = jax.tree.flatten(target)
    if len(leaves) == 1 and leaves[0] is target:
        try:
            return _LAYOUTS_BY_OBJECT[target]
        except (KeyError, TypeError):
            pass
        lay = _find_layout(target)
        try:
            _LAYOUTS_BY_OBJECT[target] = lay
        except TypeError:  # not weakly referable: no cache
            pass
        return lay
    key = (treedef, tuple((jnp.shape(v), jnp.result_type(v)) for v in leaves))
    if key not in _LAYOUTS:
        _LAYOUTS[key] = _find_layout(target)
    return _LAYOUTS[key]


def _find_layout(target) -> Layout:
    return Layout.of(jax.eval_shape(base.component(target, 0).sample_prior, jax.random.PRNGKey(0)))


@jax.jit
def _prior_draws(target, keys):
    return jax.vmap(base.resolve(target).sample_prior)(keys)


@partial(jax.jit, static_argnums=0)
@base.counted("emcee.logdensity")
def _logdensity_rows(lay: Layout, target, X, observation):
    target = base.resolve(target)
    return jax.vmap(lambda x: base.logdensity(target, lay.unflatten(x), observation))(X)


def log_prob_fn(target, observation, *, chunk: int | None = None):
    """The function emcee calls (``vectorize=True``): walkers (B, D) -> log-densities (B,),
    float64 NumPy, equal to ``logdensity(target, layout.unflatten(x), observation)``.

    With ``chunk``, the walkers go to the jitted log-density in blocks of
    exactly ``chunk`` rows (the last padded with copies of its last row, whose
    values are dropped), so one compilation serves every batch size emcee
    asks for: the whole ensemble at the start, half of it in each red-blue move."""
    lay = layout(target)
    arg = base.as_argument(target)
    dtype = jnp.result_type(float)

    def log_prob(coords):
        coords = np.asarray(coords)
        b = coords.shape[0]
        size = b if chunk is None else chunk
        out = []
        for lo in range(0, b, size):
            block = coords[lo:lo + size]
            pad = size - block.shape[0]
            if pad:
                block = np.concatenate([block, np.repeat(block[-1:], pad, 0)])
            lp = _logdensity_rows(lay, arg, jnp.asarray(block, dtype), observation)
            out.append(np.asarray(lp, dtype=np.float64)[:size - pad])
        return np.concatenate(out) if out else np.zeros(0)

    return log_prob


# ---------------------------------------------------------------- state and info


class EmceeState(NamedTuple):
    """The walkers of every ensemble between steps.

    ``coords``: (W, D) float64, the flattened walkers (:class:`Layout`), grouped by
    component; ``log_prob``: (W,) their log-densities; ``components``: (W,) int32,
    each walker's mixture component; ``evaluations``: log-density rows evaluated so
    far; ``observation``: the frame's observation."""

    coords: np.ndarray  # (W, D) float64, the walkers of every ensemble, grouped by component
    log_prob: np.ndarray  # (W,)
    components: np.ndarray  # (W,) int32
    evaluations: int  # log-density rows evaluated so far
    observation: Any


class EmceeInfo(NamedTuple):
    """One emcee step's diagnostics.

    ``acceptance``: the fraction of walkers whose proposal was accepted;
    ``mean_logdensity``: the walkers' mean log-density after the step;
    ``accepted``: (W,) bool; ``log_prob``: (W,) log-densities after the step;
    ``chain``: the walkers after the step as a position PyTree (W, ...)."""

    acceptance: jax.Array  # fraction of walkers whose proposal was accepted this step
    mean_logdensity: jax.Array  # mean log-density of the walkers after the step
    accepted: jax.Array  # (W,) bool
    log_prob: jax.Array  # (W,)
    chain: Any  # the walkers after the step, as a position PyTree (W, ...)


@partial(jax.jit, static_argnums=1)
def _numpy_seeds(rng_key, num: int):
    """``num`` ``RandomState`` seeds (four uint32 words each) drawn from a JAX key."""
    return jax.vmap(lambda k: jax.random.bits(k, (4,), jnp.uint32))(jax.random.split(rng_key, num))


def _groups(target, num_walkers: int, activity: int | None):
    n = base.num_components(target)
    if activity is not None and not 0 <= int(activity) < n:
        raise ValueError(f"activity {activity} out of range: the target has {n} components")
    acts = tuple(range(n)) if activity is None else (int(activity),)
    return tuple((a, slice(g * num_walkers, (g + 1) * num_walkers)) for g, a in enumerate(acts))


# ---------------------------------------------------------------- layer 1: init


def init(rng_key, target, observation, *, num_walkers: int, activity: int | None = None,
         counter: list | None = None) -> EmceeState:
    """Walkers drawn from each component's prior, with their log-densities."""
    import emcee

    lay = layout(target)
    groups = _groups(target, num_walkers, activity)
    coords, log_prob, comps = [], [], []
    tally = [0] if counter is None else counter
    for (a, _), key in zip(groups, jax.random.split(rng_key, len(groups))):
        comp = base.component(target, a)
        draws = _prior_draws(base.as_argument(comp), jax.random.split(key, num_walkers))
        c = np.asarray(lay.flatten(draws), np.float64)
        if not emcee.ensemble.walkers_independent(c):
            raise ValueError(f"the {num_walkers} initial walkers of component {a} are not linearly independent")
        lp = log_prob_fn(comp, observation, chunk=-(-num_walkers // 2))(c)
        tally[0] += len(c)
        bad = ~np.isfinite(lp)
        if bad.any():
            raise ValueError(f"{bad.sum()} of {num_walkers} initial walkers of component {a} have non-finite "
                             f"log-densities (e.g. {lp[bad][0]}): check the observation")
        coords.append(c)
        log_prob.append(lp)
        comps.append(np.full(num_walkers, a, np.int32))
    return EmceeState(np.concatenate(coords), np.concatenate(log_prob), np.concatenate(comps), tally[0],
                      observation)


# ---------------------------------------------------------------- layer 2: the kernel


def build_kernel(*, moves=None):
    """``kernel(rng_key, state, target) -> (state, info)``: one emcee iteration
    of every ensemble (``moves``: emcee's ``moves`` argument, default the
    stretch move)."""
    import emcee

    def kernel(rng_key, state: EmceeState, target):
        coords, log_prob = state.coords.copy(), state.log_prob.copy()
        accepted = np.zeros(coords.shape[0], bool)
        acts = [int(a) for a in dict.fromkeys(state.components.tolist())]
        tally = [0]
        words = np.asarray(_numpy_seeds(rng_key, len(acts)))
        for a, seed_words in zip(acts, words):
            sl = np.flatnonzero(state.components == a)
            f = log_prob_fn(base.component(target, a), state.observation, chunk=-(-len(sl) // 2))

            def counted(x, f=f):
                tally[0] += len(x)
                return f(x)

            sampler = emcee.EnsembleSampler(len(sl), coords.shape[1], counted, moves=moves, vectorize=True)
            start = emcee.State(coords[sl], log_prob=log_prob[sl],
                                random_state=np.random.RandomState(seed_words).get_state())
            last = sampler.run_mcmc(start, 1, skip_initial_state_check=True)
            coords[sl], log_prob[sl] = last.coords, last.log_prob
            accepted[sl] = sampler.backend.accepted > 0
        new = EmceeState(coords, log_prob, state.components, state.evaluations + tally[0], state.observation)
        chain = layout(target).unflatten(coords.astype(jnp.result_type(float)), xp=np)
        info = EmceeInfo(np.float64(accepted.mean()), np.float64(log_prob.mean()), accepted, log_prob, chain)
        return new, info

    return kernel


# ---------------------------------------------------------------- layer 3: the sampler


def make(model, *, num_walkers: int | None = None, num_steps: int = 100, activity: int | None = None,
         moves=None, seed: int = 0) -> base.Sampler:
    """emcee for the target ``model``.

    ``num_walkers``: walkers per ensemble (one ensemble per component when
    ``activity`` is None), an integer at least 2·D; default 4·D.
    ``num_steps``: emcee iterations, an integer at least 1.  ``activity``: the
    only component sampled (None: all).  ``seed``: an integer in [0, 2³² − 1].
    A bad value is a ValueError saying what was expected.
    """
    lay = layout(model)
    dim = lay.size
    num_walkers = 4 * dim if num_walkers is None else _checks.integer("num_walkers", num_walkers, minimum=1)
    if num_walkers < 2 * dim:
        raise ValueError(
            f"too few walkers: {num_walkers} per ensemble, fewer than 2·D = {2 * dim} for the "
            f"{dim}-D position (emcee's red-blue moves need at least twice as many walkers as dimensions)")
    num_steps = _checks.integer("num_steps", num_steps, minimum=1)
    seed = _checks.seed("seed", seed)
    if activity is not None:
        activity = _checks.integer("activity", activity, minimum=0)
    _groups(model, num_walkers, activity)  # an activity out of range fails here
    kernel = build_kernel(moves=moves)
    decode = jax.jit(jax.vmap(lambda m, x, c: base.component(base.resolve(m), c).decode(x),
                              in_axes=(None, 0, 0)))
    arg = base.as_argument(model)

    def init_(rng_key, observation) -> EmceeState:
        return init(jax.random.fold_in(rng_key, seed), model, observation, num_walkers=num_walkers,
                    activity=activity)

    def step(rng_key, state):
        return kernel(jax.random.fold_in(rng_key, seed), state, model)

    def run(rng_key, observation) -> base.Result:
        k0, k1 = jax.random.split(rng_key)
        state = init_(k0, observation)
        infos = []
        for key in jax.random.split(k1, num_steps):
            state, info = step(key, state)
            infos.append(info)
        info = jax.tree.map(lambda *xs: np.stack(xs), *infos)
        particles = lay.unflatten(jnp.asarray(state.coords, jnp.result_type(float)))
        comps = jnp.asarray(state.components)
        poses = decode(arg, particles, comps)
        w = jnp.full(state.coords.shape[0], 1.0 / state.coords.shape[0])
        return base.Result(particles, w, poses, base.expected_pose(poses, w), info,
                           jnp.asarray(state.evaluations, jnp.int32), comps)

    def run_frames(rng_keys, observations) -> base.Result:
        """One ``run`` per frame.  ``rng_keys``: one key per frame, or a single
        key, split into one per frame."""
        n = base.num_frames(observations)
        keys = base.frame_keys(rng_keys, n)
        out = [run(keys[i], jax.tree.map(lambda x, i=i: x[i], observations)) for i in range(n)]
        return jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *out)

    return base.Sampler("emcee", init_, step, run, run_frames)


def budget_options(model, *, particles=None, layers=None) -> dict:
    """The APF's particles × layers evaluations as walkers × steps: the fewest
    walkers emcee allows (2·D + 4) and as many steps as fit in each
    component's share of the budget.  A budget too small for 2 steps of one
    ensemble per component is a :class:`~samplers.base.BudgetError`."""
    dim = layout(model).size
    walkers = 2 * dim + 4
    budget = (particles or 100) * (layers or 10)
    groups = base.num_components(model)
    # walkers · (steps + 1) per component: the initial ensemble counts too
    steps = budget // (walkers * groups) - 1
    if steps < 2:
        raise base.BudgetError(f"a budget of {budget} evaluations is less than emcee's smallest run: {walkers} "
                               f"walkers × 3 ensembles (the initial one and 2 steps) × {groups} components = "
                               f"{walkers * 3 * groups}")
    return {"num_walkers": walkers, "num_steps": steps}


def describe_budget(model, options: dict) -> str:
    """walkers × ensembles × components = evaluations per frame."""
    walkers = int(options.get("num_walkers") or 4 * layout(model).size)  # make's defaults
    steps = int(options.get("num_steps", 100))
    groups = 1 if options.get("activity") is not None else base.num_components(model)
    return (f"{walkers} walkers × {steps + 1} ensembles (the initial one and {steps} steps) × {groups} "
            f"activities = {walkers * (steps + 1) * groups} evaluations per frame")


make.budget_options = budget_options
make.describe_budget = describe_budget
