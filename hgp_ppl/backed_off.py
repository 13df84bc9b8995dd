"""Backed-off targets: the H-GPLVM with its tree cut at a depth, so that any
sampler can recombine body parts.

In the H-GPLVM's posterior every node's latent is tied to its parent's by the
parent's GP conditional, so the body parts move as they moved together in
training: a sampler that targets it (emcee, SMC, NUTS, MALA) finds poses
close to training frames and cannot put the legs of one frame with the arms of
another.  The APF recombines by *backing off*: from one layer to the next it
searches one level lower and stops asking the parent (§4 of the paper); no
density is sampled exactly.  :class:`BackedOff` makes that move a density.

``model.backed_off(d)`` cuts every edge into depth ``d``:

- each node at depth ``d`` (*released*) loses its parent's conditional and
  gets a prior of its own over its latent space, a Gaussian kernel density
  over that node's training latents (every activity's frames pooled),
  bandwidth ``h`` (default: the model's root bandwidth, 0.5, the APF's
  Σ = 0.25 I; the latent spaces have a spread of about 1 per axis)::

      p(x_n) = 1/T Σ_t N(x_n; X_n[t], h² I)

- below a released node the usual conditionals stay: a child's latent is
  Gaussian given its parent's, each leaf's pose given its latent;
- above the cut, a node none of whose leaves it still reaches (all of them
  lie below the cut) influences nothing: its prior integrates to one, so it
  is marginalised out exactly and is not part of the position.  Nodes above
  the cut that still reach a leaf (the abdomen, a leaf at depth 1, with the
  root, for ``d = 2``) keep their conditionals, the root its prior per
  activity; then the target is a mixture over activities as the model is.

The log-density of a position (the kept nodes' latents and the observation
model's free parameters) is

    log p(x) = Σ_released log KDE_n(x_n) + Σ_kept, not released log N(x_n; μ_n(x_parent), σ²_n(x_parent))
               [+ log p(root | activity), mixed over activities, when the root is kept]
               + log p(free parameters) + log p(observation | pose(x)),

with the likelihood exactly the model's (decode the leaves, the kinematics,
the observation model).  ``d = 0`` is the model itself (nothing cut);
``d = 1`` releases the root's children; the deepest level (the leaves for
the default tree) makes every body part independent: the joint prior of the
leaves is the product of their training-latent densities, the widest the
hierarchy allows.  It is a different model, not a different sampler: what
a sampler gains in reach it loses in the prior's coordination between parts.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .pytree_model import TreeComponentTarget

LOG_2PI = float(np.log(2 * np.pi))


def _gauss_logpdf(x, mean, var):
    return -0.5 * jnp.sum((x - mean) ** 2 / var + jnp.log(var) + LOG_2PI)


def kernel_density_logpdf(x, points, bandwidth):
    """log (1/T) Σ_t N(x; points[t], bandwidth² I): x (q,), points (T, q)."""
    q = points.shape[-1]
    h2 = bandwidth**2
    lp = -0.5 * jnp.sum((x - points) ** 2, -1) / h2 - 0.5 * q * (LOG_2PI + jnp.log(h2))
    return jax.scipy.special.logsumexp(lp) - jnp.log(points.shape[0])


def tree_structure(model, depth: int) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(kept nodes top-down, released nodes) of ``model`` cut at ``depth``."""
    levels = model.levels
    at = {n: k for k, level in enumerate(levels) for n in level}
    tree = model.tree
    released = tuple(n for n in model.nodes if at[n] == depth)
    kept = []
    for n in model.nodes:
        # at or below the cut, or above it and still reaching a leaf above it
        if at[n] >= depth or any(at[leaf] < depth for leaf in tree.leaves_below(n)):
            kept.append(n)
    return tuple(kept), released


def check_depth(model, depth) -> int:
    """``depth`` as an int in [0, deepest level], else ValueError saying so."""
    deepest = len(model.levels) - 1
    if isinstance(depth, (bool, np.bool_)) or not isinstance(depth, (int, np.integer)) or not 0 <= depth <= deepest:
        raise ValueError(f"backed-off depth must be an integer from 0 (the model itself) to {deepest} "
                         f"(the deepest level of the tree: {', '.join(model.levels[deepest])}), got {depth!r}")
    return int(depth)


@jax.tree_util.register_pytree_node_class
class BackedOff:
    """The H-GPLVM ``model`` cut at ``depth`` (see the module docstring): a
    target for any sampler (:mod:`samplers.base`), a mixture over activities
    when the root is kept.  Build it with :meth:`hgp_ppl.model.HGPLVM.backed_off`."""

    def __init__(self, model, depth: int, bandwidth=None):
        depth = check_depth(model, depth)
        if depth == 0:
            raise ValueError("depth 0 is the model itself: use the model (model.backed_off(0) returns it)")
        self.model = model
        self.depth = depth
        self.bandwidth = model.root_bandwidth if bandwidth is None else bandwidth

    # ------------------------------------------------------------ PyTree

    def tree_flatten(self):
        """PyTree leaves ``(model, bandwidth)``; the depth is static."""
        return (self.model, self.bandwidth), self.depth

    @classmethod
    def tree_unflatten(cls, depth, children):
        """Rebuild from :meth:`tree_flatten`'s output without checking the depth again."""
        self = object.__new__(cls)
        self.model, self.bandwidth = children
        self.depth = depth
        return self

    def __repr__(self):
        return f"BackedOff(depth={self.depth}, released={list(self.released)}, kept={list(self.kept_nodes)})"

    # ------------------------------------------------------------ structure

    @property
    def kept_nodes(self) -> tuple[str, ...]:
        """The nodes whose latents make a position, top-down."""
        return tree_structure(self.model, self.depth)[0]

    @property
    def released(self) -> tuple[str, ...]:
        """The nodes at the cut, each with its own kernel-density prior."""
        return tree_structure(self.model, self.depth)[1]

    @property
    def keeps_root(self) -> bool:
        """Whether the root's latent is part of a position (then the target is a mixture)."""
        return self.model.tree.root in self.kept_nodes

    @property
    def num_components(self) -> int:
        """The model's activities when the root is kept (a mixture), else 1."""
        return self.model.num_components if self.keeps_root else 1

    def component(self, activity) -> BackedOffActivity:
        """The target given ``activity`` (may be traced): a
        :class:`BackedOffActivity` (the activity matters only when the root is kept)."""
        return BackedOffActivity(self, jnp.asarray(activity, jnp.int32))

    # ------------------------------------------------------------ what the model supplies (host side too)

    @property
    def observation_model(self):
        """The model's observation model."""
        return self.model.observation_model

    @property
    def free_parameters(self) -> dict:
        """The observation model's free parameters, as the model's: ``{name: dispersion sd}``."""
        return self.model.free_parameters

    @property
    def skeleton(self):
        """The model's skeleton: host side only."""
        return self.model.skeleton

    @property
    def layout(self):
        """The model's pose layout (:class:`~hgp_ppl.pose.PoseLayout`): host side only."""
        return self.model.layout

    @property
    def trained(self):
        """The model's training record: host side only."""
        return self.model.trained

    @property
    def activities(self) -> tuple[str, ...]:
        """The model's activity names, one per mixture component."""
        return self.model.activities

    @property
    def marker_names(self) -> tuple[str, ...]:
        """The names of the 15 markers, as the model's."""
        return self.model.marker_names

    def markers(self, pose):
        """The model's kinematics: pose (50,) -> 15 markers (15, 3) in mm, zero root."""
        return self.model.markers(pose)

    def markers_batch(self, poses):
        """The model's :meth:`~hgp_ppl.model.HGPLVM.markers_batch`: poses (..., 50) -> (..., 15, 3) mm."""
        return self.model.markers_batch(poses)

    def with_observation_model(self, observation_model) -> BackedOff:
        """The same cut (depth and bandwidth) of the model with another observation model."""
        return BackedOff(self.model.with_observation_model(observation_model), self.depth, self.bandwidth)

    def training_latents(self, node: str):
        """The training latents (T, q) of a non-root node: its kernel density's centres."""
        return self.model.node_latents[node]

    # ------------------------------------------------------------ the density

    def log_prior_given(self, position: dict, activity=0):
        """The log prior of ``position`` given ``activity`` (which matters only when the root is kept)."""
        m = self.model
        released = set(self.released)
        total = jnp.asarray(0.0)
        for n in self.kept_nodes:
            x = position[n]
            if n == m.tree.root:
                total = total + m.log_root_prior(x, activity)
            elif n in released:
                total = total + kernel_density_logpdf(x, self.training_latents(n), self.bandwidth)
            else:
                mean, var = m.conditional(n, position[m.parent(n)], activity)
                total = total + _gauss_logpdf(x, mean, var)
        return total + m.observation_model.log_prior(position)

    def log_prior(self, position: dict):
        """The log prior: mixed over activities (equal weights) when the root is kept."""
        if not self.keeps_root:
            return self.log_prior_given(position, 0)
        A = self.num_components
        per = jax.vmap(lambda a: self.log_prior_given(position, a))(jnp.arange(A))
        return jax.scipy.special.logsumexp(per) - jnp.log(A)

    def log_likelihood(self, position: dict, observation):
        """The model's log-likelihood: decode the leaves, kinematics, observation model."""
        return self.model.log_likelihood(position, observation)

    def logdensity(self, position: dict, observation):
        """``log_prior + log_likelihood`` of ``position`` for ``observation``: a scalar."""
        return self.log_prior(position) + self.log_likelihood(position, observation)

    def decode(self, position: dict):
        """Latents -> 50-D pose (degrees): each leaf's conditional mean."""
        return self.model.decode(position)

    def sample(self, rng_key, activity=0) -> dict:
        """An ancestral draw given ``activity``: released nodes from their
        kernel densities (a training latent picked uniformly plus N(0, h² I)),
        the kept root from its prior, the rest from their conditionals."""
        m = self.model
        released = set(self.released)
        keys = jax.random.split(rng_key, len(self.kept_nodes) + 1)
        out = dict(m.observation_model.sample_prior(keys[-1]))
        for key, n in zip(keys, self.kept_nodes):
            if n == m.tree.root:
                out[n] = m._sample_root(key, activity)
            elif n in released:
                X = self.training_latents(n)
                k_pick, k_noise = jax.random.split(key)
                i = jax.random.randint(k_pick, (), 0, X.shape[0])
                out[n] = X[i] + self.bandwidth * jax.random.normal(k_noise, X.shape[-1:], X.dtype)
            else:
                mean, var = m.conditional(n, out[m.parent(n)], activity)
                out[n] = mean + jnp.sqrt(var) * jax.random.normal(key, mean.shape, mean.dtype)
        return out

    def sample_prior(self, rng_key) -> dict:
        """A draw from the prior (an activity uniformly first when the root is kept)."""
        k_act, k = jax.random.split(rng_key)
        return self.sample(k, jax.random.randint(k_act, (), 0, self.num_components))


@jax.tree_util.register_pytree_node_class
class BackedOffActivity(TreeComponentTarget):
    """A backed-off target given one activity: a plain target."""
