"""emcee's affine-invariant ensemble sampler on the full latent trace of one root.

For one activity (root) a, the state is the vector of every node's latent in
``model.node_names`` order (the ``"activity"`` entry excluded, held fixed at
a), and the target is the model's own ``logdensity``, vectorised as
``jax.jit(jax.vmap(logdensity))`` and handed to
``emcee.EnsembleSampler(..., vectorize=True)``.

- Walkers start at the learned latents of that activity's training frames
  (``model.training_trace(i)`` for the rows ``i`` that
  ``model.root_training_latents()`` tags with a), each perturbed by
  N(0, init_scale² I).
- Extra particle parameters the model asks for (``particle_parameters``,
  e.g. the 2D pelvis offset) join the vector after the latents; walkers
  start at their initial value plus N(0, sd²) with the sd the model gives;
  the model's prior leaves them flat.
- With ``activity=None`` one ensemble of ``num_walkers`` runs per activity
  (the budget split evenly between activities), and the final walkers are
  pooled with equal weights.
  Pooling does not weigh activities by their evidence: each activity gets
  its share of the walkers whatever the observation says.
- Randomness comes only from the JAX key handed to ``init``/``step``/``run``:
  each emcee iteration gets a ``numpy.random.RandomState`` seeded from its
  key (emcee 3 draws from a ``RandomState``; nothing draws from NumPy's global
  generator), so the same key gives the same result.
- ``logdensity_evaluations`` counts the rows actually passed to the
  log-density: ``walkers · (steps + 1)``, the one extra being the initial
  ensemble, whose log-densities every emcee run needs.
"""

from __future__ import annotations

import weakref
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .base import Result, Sampler, expected_pose, extra_parameters, frame_keys

# ---------------------------------------------------------------- flat traces


def layout(model, observation=None) -> tuple[tuple[str, tuple[int, ...]], ...]:
    """(name, shape) of the flat vector's blocks: every node's latent in
    ``model.node_names`` order, then (given an observation) the model's extra
    particle parameters for it (``particle_parameters``, e.g. the 2D pelvis
    offset), by name."""
    blocks = tuple((n, (int(model.latent_dim(n)),)) for n in model.node_names)
    if observation is None:
        return blocks
    extras = extra_parameters(model, observation)
    return blocks + tuple((k, tuple(jnp.shape(extras[k][0]))) for k in sorted(extras))


def _size(shape) -> int:
    return int(np.prod(shape, dtype=int))


def flatten(trace: dict, model, observation=None):
    """A trace (leading axes allowed) -> its continuous entries concatenated, (..., D)."""
    blocks = layout(model, observation)
    lead = jnp.shape(trace[blocks[0][0]])[:-1]
    return jnp.concatenate([jnp.reshape(jnp.asarray(trace[k]), lead + (_size(s),)) for k, s in blocks], axis=-1)


def unflatten(vector, model, activity, observation=None, *, xp=jnp) -> dict:
    """(..., D) -> a trace with those entries and ``"activity"`` = ``activity``
    (broadcast to the leading axes)."""
    vector = xp.asarray(vector)
    lead = vector.shape[:-1]
    out, start = {}, 0
    for k, shape in layout(model, observation):
        out[k] = vector[..., start:start + _size(shape)].reshape(lead + shape)
        start += _size(shape)
    if start != vector.shape[-1]:
        raise ValueError(f"a {vector.shape[-1]}-D vector for a {start}-D trace")
    out["activity"] = xp.broadcast_to(xp.asarray(activity, xp.int32), lead)
    return out


_BATCHED: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def batched_logdensity(model):
    """``jax.jit(jax.vmap(logdensity))`` over flat walkers: ``(X (B, D), activity (B,),
    observation) -> (B,)``; one per model (kept while the model lives), so
    every sampler and ``log_prob_fn`` of a model share its compilations."""
    try:
        return _BATCHED[model]
    except (KeyError, TypeError):
        pass

    ref = weakref.ref(model)  # the cache must not keep its key alive

    def one(x, a, observation):
        m = ref()
        return m.logdensity(unflatten(x, m, a, observation), observation)

    fn = jax.jit(jax.vmap(one, in_axes=(0, 0, None)))
    try:
        _BATCHED[model] = fn
    except TypeError:  # a model that cannot be weakly referenced: no sharing
        pass
    return fn


def log_prob_fn(model, observation, activity: int, batched=None, chunk: int | None = None):
    """The function emcee calls (``vectorize=True``): walkers (B, D) -> log-densities (B,),
    float64 NumPy, equal to ``model.logdensity(unflatten(x, model, activity, observation),
    observation)``.

    With ``chunk``, the walkers go to the jitted log-density in blocks of
    exactly ``chunk`` rows (the last padded with copies of its last row, whose
    values are dropped), so one compilation serves every batch size emcee
    asks for: the whole ensemble at the start, half of it in each red-blue
    move."""
    batched = batched_logdensity(model) if batched is None else batched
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
            lp = batched(jnp.asarray(block, dtype), jnp.full(size, activity, jnp.int32), observation)
            out.append(np.asarray(lp, dtype=np.float64)[:size - pad])
        return np.concatenate(out) if out else np.zeros(0)

    return log_prob


# ---------------------------------------------------------------- state and info


class EmceeState(NamedTuple):
    coords: np.ndarray  # (W, D) float64, the walkers of every ensemble, grouped by activity
    log_prob: np.ndarray  # (W,)
    activity: np.ndarray  # (W,) int32
    evaluations: int  # log-density rows evaluated so far
    observation: Any


class EmceeInfo(NamedTuple):
    acceptance: jax.Array  # fraction of walkers whose proposal was accepted this step
    mean_logdensity: jax.Array  # mean log-density of the walkers after the step
    accepted: jax.Array  # (W,) bool
    log_prob: jax.Array  # (W,)
    chain: dict  # the walkers after the step, as a trace PyTree (W, ...)


@partial(jax.jit, static_argnums=1)
def _numpy_seeds(rng_key, num: int):
    """``num`` ``RandomState`` seeds (four uint32 words each) drawn from a JAX key."""
    return jax.vmap(lambda k: jax.random.bits(k, (4,), jnp.uint32))(jax.random.split(rng_key, num))


def make(model, *, num_walkers: int | None = None, num_steps: int = 100, activity: int | None = None,
         init_scale: float = 1e-2, moves=None, seed: int = 0) -> Sampler:
    """emcee for ``model``.

    ``num_walkers``: walkers per ensemble (one ensemble per activity when
    ``activity`` is None), at least 2·D; default 4·D.  ``num_steps``: emcee
    iterations.  ``activity``: the root sampled (None: every activity, one
    ensemble each).  ``init_scale``: standard deviation of the Gaussian noise
    added to the training latents the walkers start from.  ``moves``: emcee's
    ``moves`` argument (default: the stretch move).  ``seed`` is folded into
    the keys handed to ``init`` and ``step`` (two seeds, two streams from one key).
    """
    import emcee

    dim = sum(_size(shape) for _, shape in layout(model))  # latents; extra parameters come on top
    num_activities = len(model.activities)
    acts = tuple(range(num_activities)) if activity is None else (int(activity),)
    if activity is not None and not 0 <= int(activity) < num_activities:
        raise ValueError(f"activity {activity} out of range: the model has {num_activities} activities")
    num_walkers = 4 * dim if num_walkers is None else int(num_walkers)
    if num_walkers < 2 * dim:
        raise ValueError(
            f"too few walkers: {num_walkers} per ensemble, fewer than 2·D = {2 * dim} for the "
            f"{dim}-D trace (emcee's red-blue moves need at least twice as many walkers as dimensions)")
    sizes = [num_walkers] * len(acts)
    if num_steps < 1:
        raise ValueError(f"num_steps must be at least 1, got {num_steps}")
    bounds = np.cumsum([0] + sizes)
    groups = tuple((a, slice(int(bounds[g]), int(bounds[g + 1]))) for g, a in enumerate(acts))
    walker_activity = np.concatenate([np.full(n, a, np.int32) for a, n in zip(acts, sizes)])

    # Training latents per activity, found through the protocol: the rows that
    # root_training_latents tags with the activity, read with training_trace.
    root_X, root_act = (np.asarray(v) for v in model.root_training_latents())
    starts = {}
    for a in acts:
        rows = np.flatnonzero(root_act == a)
        if rows.size == 0:
            raise ValueError(f"activity {a} has no training latents to start the walkers from")
        traces = [model.training_trace(int(i)) for i in rows]
        for i, t in zip(rows, traces):
            if int(t["activity"]) != a or not np.allclose(np.asarray(t[model.root]), root_X[i]):
                raise ValueError(
                    f"training_trace({i}) is not the row root_training_latents() tags with activity {a}: "
                    "the model's training rows are not in the order its root latents are listed")
        starts[a] = np.stack([np.asarray(flatten(t, model)) for t in traces]).astype(np.float64)

    batched = batched_logdensity(model)
    decode = jax.jit(jax.vmap(model.decode))

    chunk = -(-num_walkers // 2)  # ceil: half an ensemble, one compiled shape

    def counted(observation, a, tally):
        f = log_prob_fn(model, observation, a, batched, chunk)

        def log_prob(coords):
            tally[0] += len(coords)
            return f(coords)

        return log_prob

    def init(rng_key, observation) -> EmceeState:
        rng_key = jax.random.fold_in(rng_key, seed)  # as in step: `seed` picks the stream
        extras = extra_parameters(model, observation)
        total = dim + sum(_size(jnp.shape(start)) for start, _ in extras.values())
        if num_walkers < 2 * total:
            raise ValueError(
                f"too few walkers: {num_walkers} per ensemble, fewer than 2·D = {2 * total} for the "
                f"{dim}-D latents and the extra parameters {sorted(extras)}")
        coords, log_prob = [], []
        tally = [0]
        for (a, sl), key in zip(groups, jax.random.split(rng_key, len(groups))):
            k_pick, k_noise, k_extra = jax.random.split(key, 3)
            n, X = sl.stop - sl.start, starts[a]
            order = np.asarray(jax.random.permutation(k_pick, X.shape[0]))
            picked = X[np.resize(order, n)]  # distinct frames first, cycling if more walkers
            noise = np.asarray(jax.random.normal(k_noise, picked.shape), np.float64)
            blocks = [picked + init_scale * noise]
            for k, kk in zip(sorted(extras), jax.random.split(k_extra, max(len(extras), 1))):
                start, sd = (np.asarray(v, np.float64) for v in extras[k])  # initial value, dispersion
                z = np.asarray(jax.random.normal(kk, (n,) + start.shape), np.float64)
                blocks.append((start + sd * z).reshape(n, -1))
            c = np.concatenate(blocks, axis=1)
            if not emcee.ensemble.walkers_independent(c):
                raise ValueError(
                    f"the {n} initial walkers of activity {a} are not linearly independent "
                    f"(init_scale={init_scale}); raise init_scale")
            lp = counted(observation, a, tally)(c)
            bad = ~np.isfinite(lp)
            if bad.any():
                raise ValueError(
                    f"{bad.sum()} of {n} initial walkers of activity {a} have non-finite log-densities "
                    f"(e.g. {lp[bad][0]}); the training latents plus N(0, {init_scale}²) noise should be "
                    "finite: lower init_scale or check the observation")
            coords.append(c)
            log_prob.append(lp)
        return EmceeState(np.concatenate(coords), np.concatenate(log_prob), walker_activity, tally[0],
                          observation)

    def step(rng_key, state: EmceeState):
        """One emcee iteration of every ensemble."""
        coords, log_prob = state.coords.copy(), state.log_prob.copy()
        accepted = np.zeros(coords.shape[0], bool)
        tally = [0]
        words = np.asarray(_numpy_seeds(jax.random.fold_in(rng_key, seed), len(groups)))
        for (a, sl), seed_words in zip(groups, words):
            sampler = emcee.EnsembleSampler(sl.stop - sl.start, coords.shape[1],
                                            counted(state.observation, a, tally), moves=moves, vectorize=True)
            start = emcee.State(coords[sl], log_prob=log_prob[sl],
                                random_state=np.random.RandomState(seed_words).get_state())
            last = sampler.run_mcmc(start, 1, skip_initial_state_check=True)
            coords[sl], log_prob[sl] = last.coords, last.log_prob
            accepted[sl] = sampler.backend.accepted > 0
        new = EmceeState(coords, log_prob, state.activity, state.evaluations + tally[0], state.observation)
        chain = unflatten(coords.astype(np.float32), model, state.activity, state.observation, xp=np)
        info = EmceeInfo(np.float64(accepted.mean()), np.float64(log_prob.mean()), accepted, log_prob, chain)
        return new, info

    def run(rng_key, observation) -> Result:
        k0, k1 = jax.random.split(rng_key)
        state = init(k0, observation)
        infos = []
        keys = jax.random.split(k1, num_steps)
        for i in range(num_steps):
            state, info = step(keys[i], state)
            infos.append(info)
        info = jax.tree.map(lambda *xs: np.stack(xs), *infos)
        particles = unflatten(jnp.asarray(state.coords, jnp.result_type(float)), model, state.activity,
                              observation)
        poses = decode(particles)
        w = jnp.full(state.coords.shape[0], 1.0 / state.coords.shape[0])
        return Result(particles, w, poses, expected_pose(poses, w), info,
                      jnp.asarray(state.evaluations, jnp.int32))

    def run_frames(rng_keys, observations) -> Result:
        """One ``run`` per frame.  ``rng_keys``: one key per frame, or a single
        key, split into one per frame."""
        n = jax.tree.leaves(observations)[0].shape[0]
        keys = frame_keys(rng_keys, n)
        out = [run(keys[i], jax.tree.map(lambda x, i=i: x[i], observations)) for i in range(n)]
        return jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *out)

    return Sampler("emcee", init, step, run, run_frames)
