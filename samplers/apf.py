"""The annealed particle filter with hierarchical back-off and crossover (§4).

One frame, N particles, R annealing layers:

1. Initial particles: uniform draws from the training root latents of all
   activities (each particle keeps its activity), perturbed with N(0, Σ).
2. Layer r weighs each particle by the observation likelihood of the pose it
   describes: the latents of the nodes being searched (the *frontier*) are
   descended through the conditional means to the leaves and the pose.
3. β_r is found by bisection so that the survival rate, ESS(w^β) / N, equals
   α_r; the particles are resampled in proportion to w^β_r.
4. Back-off: the search descends one level (``schedule``).  For every node
   newly searched, each resampled particle draws one sample from the node's
   conditional given its parent, with the covariance inflated to Σ_r; then
   **crossover**: each such node's N new latents are independently permuted
   across particles (sampling without replacement), so particle n combines
   child latents of different parents.  Nodes still searched (back-off has
   stopped: leaves, or a node above a subtree with no observed markers) keep
   their latent plus the same N(0, Σ_r) noise.
5. After the last layer, the final weights are w^β_R, normalised.

Σ_r is Σ rescaled by the survival rates (Deutscher & Reid): with
``noise="cumulative"`` (default) Σ_r = Σ · α_0 ··· α_r, with ``noise="layer"``
Σ_r = Σ · α_r.  Back-off never goes below a node one of whose children moves
only missing markers (§4.2, §5.3) unless ``respect_missing=False``.

Extra per-particle parameters an observation model asks for (the pelvis
offset of the 2D model, §5.2) start at their given value plus their sd and are
dispersed at every layer with that sd rescaled like Σ.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import resampling
from .base import Result, Sampler, expected_pose, extra_parameters, run_frames_vmapped


@dataclass(frozen=True)
class APFConfig:
    num_particles: int = 100
    num_layers: int = 10
    survival_rate: float | tuple[float, ...] = 0.5  # α_r, one value or one per layer
    sigma: float = 0.25  # Σ = sigma · I in every latent space (a variance)
    schedule: tuple[int, ...] | None = None  # tree depth searched at each layer
    resampling: str = "systematic"
    noise: str = "cumulative"  # or "layer"
    respect_missing: bool = True
    crossover: bool = True
    bisection_steps: int = 60

    def survival_rates(self) -> np.ndarray:
        a = np.broadcast_to(np.asarray(self.survival_rate, dtype=float), (self.num_layers,))
        if np.any((a <= 0) | (a > 1)):
            raise ValueError(f"survival rates must lie in (0, 1], got {self.survival_rate}")
        return a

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
    particles: dict  # trace PyTree, leading axis N
    layer: jax.Array  # int32: the layer about to be weighed
    observation: object


class APFInfo(NamedTuple):
    beta: jax.Array
    ess: jax.Array
    survival: jax.Array
    frontier: jax.Array  # (num_nodes,) bool: the nodes searched at this layer
    noise: jax.Array  # Σ_r applied after this layer


def bisect_beta(loglik, target_survival, steps: int = 60):
    """β such that ESS(exp(β · loglik)) / N ≈ target (ESS falls as β grows).

    Bisection in log β over [1e-9, 1e9]; if even the largest β keeps the
    survival rate above the target (all weights equal), that β is returned.
    """
    n = loglik.shape[0]
    ll = jnp.where(jnp.isfinite(loglik), loglik, -1e30)
    ll = ll - jnp.max(ll)

    def survival(log_beta):
        lw = jnp.exp(log_beta) * ll
        ess = jnp.exp(2 * jax.scipy.special.logsumexp(lw) - jax.scipy.special.logsumexp(2 * lw))
        return ess / n

    def body(_, bounds):
        lo, hi = bounds
        mid = 0.5 * (lo + hi)
        too_many = survival(mid) > target_survival  # survival still high: β can grow
        return jnp.where(too_many, mid, lo), jnp.where(too_many, hi, mid)

    lo, hi = jax.lax.fori_loop(0, steps, body, (jnp.log(1e-9), jnp.log(1e9)))
    return jnp.exp(0.5 * (lo + hi))


def make(model, config: APFConfig | None = None, **options) -> Sampler:
    """The APF for ``model`` (see :class:`APFConfig` for the options)."""
    config = config or APFConfig(**options)
    names = tuple(model.node_names)
    parent = {n: model.parent(n) for n in names}
    depth = {n: d for d, level in enumerate(model.levels) for n in level}
    leaf = {n: not model.children(n) for n in names}
    N, R = config.num_particles, config.num_layers
    depths = jnp.asarray(config.depths(len(model.levels)))
    alphas = jnp.asarray(config.survival_rates())
    noise = jnp.asarray(config.noise_variances())
    resample = resampling.SCHEMES[config.resampling]
    root = model.root
    root_X, root_act = model.root_training_latents()
    marker_sets = {n: np.asarray(model.markers_of[n], dtype=np.int32) for n in names}

    def can_back_off(mask):
        """Per node: may the search descend below it?  Not if a child moves only missing markers."""
        out = {}
        for n in names:
            ok = jnp.asarray(True)
            if config.respect_missing:
                for c in model.children(n):
                    if marker_sets[c].size:
                        ok = ok & (jnp.sum(mask[marker_sets[c]]) > 0)
            out[n] = ok
        return out

    def frontier(d, can):
        reached = {root: jnp.asarray(True)}
        in_f = {}
        for n in names:
            r = reached[n]
            stop = (depth[n] >= d) | leaf[n] | ~can[n]
            in_f[n] = r & stop
            for c in model.children(n):
                reached[c] = r & ~stop
        return in_f

    def effective(particles, in_f):
        """Latents with every node below the frontier set to its conditional mean."""
        eff, under = {}, {root: jnp.asarray(False)}
        eff[root] = particles[root]
        for n in names[1:]:
            p = parent[n]
            under[n] = under[p] | in_f[p]
            mean = jax.vmap(lambda x, a, n=n: model.conditional(n, x, a)[0])(eff[p], particles["activity"])
            eff[n] = jnp.where(under[n], mean, particles[n])
        out = dict(particles)
        out.update(eff)
        return out

    def loglik(trace, observation):
        return model.log_likelihood(model.markers(model.decode(trace)), observation, trace)

    batched_loglik = jax.vmap(loglik, in_axes=(0, None))

    def init(rng_key, observation) -> APFState:
        k1, k2 = jax.random.split(rng_key)
        k3 = jax.random.fold_in(k2, 1)  # extra parameters: a key of their own
        i = jax.random.randint(k1, (N,), 0, root_X.shape[0])
        particles = {n: jnp.zeros((N, model.latent_dim(n))) for n in names}
        particles[root] = root_X[i] + jnp.sqrt(config.sigma) * jax.random.normal(k2, (N, root_X.shape[1]))
        particles["activity"] = root_act[i]
        extras = extra_parameters(model, observation)
        for key, (k_name, (start, sd)) in zip(jax.random.split(k3, max(1, len(extras))), extras.items()):
            particles[k_name] = start + sd * jax.random.normal(key, (N,))
        return APFState(particles, jnp.asarray(0, jnp.int32), observation)

    def weigh(state: APFState):
        mask = state.observation.mask
        can = can_back_off(mask)
        in_f = frontier(depths[state.layer], can)
        eff = effective(state.particles, in_f)
        ll = batched_loglik(eff, state.observation)
        beta = bisect_beta(ll, alphas[state.layer], config.bisection_steps)
        lw = beta * jnp.where(jnp.isfinite(ll), ll, -1e30)
        w = jnp.exp(lw - jax.scipy.special.logsumexp(lw))
        return can, in_f, eff, w, beta

    def step(rng_key, state: APFState):
        """Weigh layer ``state.layer``, resample, and back off into the next layer."""
        k_res, k_noise, k_perm = jax.random.split(rng_key, 3)
        can, in_f, eff, w, beta = weigh(state)
        ess = 1.0 / jnp.sum(w**2)
        idx = resample(k_res, w, N)
        chosen = jax.tree.map(lambda v: v[idx], eff)
        nxt = frontier(depths[jnp.minimum(state.layer + 1, R - 1)], can)
        var = noise[state.layer]
        new = dict(chosen)
        noise_keys = dict(zip(names, jax.random.split(k_noise, len(names))))
        perm_keys = dict(zip(names, jax.random.split(k_perm, len(names))))
        for n in names:
            eps = jnp.sqrt(var) * jax.random.normal(noise_keys[n], chosen[n].shape)
            kept = nxt[n] & in_f[n]
            fresh = nxt[n] & ~in_f[n]
            if n == root:
                drawn = chosen[n]
            else:
                p = parent[n]
                drawn = jax.vmap(lambda x, a, n=n: model.conditional(n, x, a)[0])(new[p], chosen["activity"])
                if config.crossover:
                    drawn = drawn[jax.random.permutation(perm_keys[n], N)]
                    eps = eps[jax.random.permutation(perm_keys[n], N)]
            new[n] = jnp.where(kept, chosen[n] + eps, jnp.where(fresh, drawn + eps, chosen[n]))
        # Extra particle parameters (e.g. the pelvis offset) are dispersed with
        # their own sd, rescaled like Σ.
        extras = extra_parameters(model, state.observation)
        k_extra = jax.random.fold_in(k_noise, len(names))
        for key, (k_name, (_, sd)) in zip(jax.random.split(k_extra, max(1, len(extras))), extras.items()):
            new[k_name] = chosen[k_name] + sd * jnp.sqrt(var / config.sigma) * jax.random.normal(key, (N,))
        info = APFInfo(beta, ess, ess / N, jnp.stack([in_f[n] for n in names]), var)
        return APFState(new, state.layer + 1, state.observation), info

    def run(rng_key, observation) -> Result:
        k0, k1 = jax.random.split(rng_key)
        state = init(k0, observation)
        state, infos = jax.lax.scan(lambda s, k: step(k, s), state, jax.random.split(k1, R - 1))
        _, in_f, eff, w, beta = weigh(state)
        last = APFInfo(beta, 1.0 / jnp.sum(w**2), 1.0 / jnp.sum(w**2) / N,
                       jnp.stack([in_f[n] for n in names]), jnp.asarray(0.0, noise.dtype))
        info = jax.tree.map(lambda a, b: jnp.concatenate([a, b[None]]), infos, last)
        poses = jax.vmap(model.decode)(eff)
        return Result(eff, w, poses, expected_pose(poses, w), info, jnp.asarray(N * R, jnp.int32))

    run_jit = jax.jit(run)
    return Sampler("apf", init, step, run_jit, run_frames_vmapped(run))
