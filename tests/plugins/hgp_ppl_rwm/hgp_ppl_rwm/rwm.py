"""Random-walk Metropolis on a target (docs/tutorial-write-your-own-sampler.md): per mixture component,
``num_chains`` chains start at prior draws; a step proposes ``x + step_size * N(0, I)`` on the flattened
position and accepts it with probability min(1, p(y) / p(x)), p the component's ``base.logdensity``."""
from functools import partial

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree

from samplers import base


def by_component(model, fn, *args):
    """``fn(target, *one chain's args)`` on every chain, vmapped over the chains of each component and
    over the components (``base.component`` with a traced index): leading axes (A, C)."""
    def group(index, *xs):
        return jax.vmap(partial(fn, base.component(model, index)))(*xs)
    return jax.vmap(group)(jnp.arange(base.num_components(model)), *args)


def init(model, rng_key, observation, num_chains):
    """The state: positions (A, C, ...) from each component's prior, their log-densities, the observation."""
    keys = jax.random.split(rng_key, (base.num_components(model), num_chains))
    x = by_component(model, lambda t, k: t.sample_prior(k), keys)
    return x, by_component(model, lambda t, p: base.logdensity(t, p, observation), x), observation


def kernel(model, rng_key, state, step_size):
    """One Metropolis step of every chain: (new state, acceptance rate)."""
    x, lp, observation = state

    def move(target, key, x, lp):
        k_move, k_accept = jax.random.split(key)
        flat, unravel = ravel_pytree(x)
        y = unravel(flat + step_size * jax.random.normal(k_move, flat.shape, flat.dtype))
        ly = base.logdensity(target, y, observation)
        ok = jnp.log(jax.random.uniform(k_accept)) < ly - lp  # a NaN proposal is rejected
        return jax.tree.map(lambda u, v: jnp.where(ok, u, v), y, x), jnp.where(ok, ly, lp), ok

    x, lp, ok = by_component(model, move, jax.random.split(rng_key, lp.shape), x, lp)
    return (x, lp, observation), ok.mean()


def run(model, rng_key, observation, num_chains, num_steps, step_size):
    """One frame: every chain's final state, equally weighted; chains × (steps + 1) evaluations."""
    k_init, k_steps = jax.random.split(rng_key)
    (x, _, _), acceptance = jax.lax.scan(lambda s, k: kernel(model, k, s, step_size),
                                         init(model, k_init, observation, num_chains),
                                         jax.random.split(k_steps, num_steps))
    particles = jax.tree.map(lambda v: v.reshape((-1,) + v.shape[2:]), x)
    comps = jnp.repeat(jnp.arange(base.num_components(model)), num_chains)
    poses, w = base.decode_particles(model, particles, comps), jnp.full(comps.shape, 1.0 / comps.size)
    return base.Result(particles, w, poses, base.expected_pose(poses, w), {"acceptance": acceptance},
                       jnp.asarray(comps.size * (num_steps + 1), jnp.int32), comps)


def run_frames(model, rng_keys, observations, *options):
    return jax.vmap(lambda k, o: run(model, k, o, *options))(rng_keys, observations)


@partial(jax.jit, static_argnums=(0, 1))
def jitted(fn, options, model, *args):
    """``fn(model, *args, *options)``, compiled once per function, options and shapes."""
    return fn(base.resolve(model), *args, *options)


def make(model, *, num_chains: int = 50, num_steps: int = 9, step_size: float = 0.02) -> base.Sampler:
    """Random-walk Metropolis on ``model``: ``num_chains`` chains per component, ``num_steps`` steps each."""
    m, opts = base.as_argument(model), (num_chains, num_steps, step_size)
    return base.Sampler("rwm", lambda k, o: jitted(init, opts[:1], m, k, o),
                        lambda k, s: jitted(kernel, opts[2:], m, k, s), lambda k, o: jitted(run, opts, m, k, o),
                        lambda ks, os: jitted(run_frames, opts, m, base.frame_keys(ks, base.num_frames(os)), os))


def budget_options(model, *, particles=None, layers=None) -> dict:
    """particles × layers evaluations as chains × (steps + 1): the particles split over the components."""
    n, budget = base.num_components(model), (particles or 100) * (layers or 10)
    chains = max(1, min((particles or 100) // n, budget // (2 * n)))
    return {"num_chains": chains, "num_steps": max(1, budget // (chains * n) - 1)}


make.budget_options = budget_options
