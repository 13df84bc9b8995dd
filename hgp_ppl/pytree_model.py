"""What the H-GPLVM and the GPDM baseline share as registered PyTrees.

A model's arrays are PyTree leaves (``_LEAVES``) and its structure static
(``_STATIC``), so it can be passed into jitted functions and one compilation
serves every model of the same shapes.  Its host-side record (``_HOST``: the
training record, the skeleton, the pose layout) is not part of the PyTree: a
model rebuilt from its leaves (inside ``jit``) has none, and asking for it says
so.  Subclasses register themselves with ``jax.tree_util.register_pytree_node_class``.
"""

from __future__ import annotations

import copy

import jax
import jax.numpy as jnp
import numpy as np

from .kinematics import MARKER_NAMES, markers


class PyTreeModel:
    """Base of the models registered as PyTrees (see the module docstring):
    ``_LEAVES`` are the leaves, ``_STATIC`` the static structure, ``_HOST`` the
    host-side record (None in a model rebuilt from its leaves)."""

    _LEAVES: tuple[str, ...] = ()
    _STATIC: tuple[str, ...] = ()
    _HOST: tuple[str, ...] = ()

    def tree_flatten(self):
        """PyTree leaves (the ``_LEAVES`` attributes) and static data (the ``_STATIC`` ones)."""
        return tuple(getattr(self, k) for k in self._LEAVES), tuple(getattr(self, k) for k in self._STATIC)

    @classmethod
    def tree_unflatten(cls, static, leaves):
        """Rebuild from :meth:`tree_flatten`'s output; the ``_HOST`` attributes are None."""
        self = object.__new__(cls)
        for k, v in zip(cls._LEAVES, leaves):
            setattr(self, k, v)
        for k, v in zip(cls._STATIC, static):
            setattr(self, k, v)
        for k in cls._HOST:
            setattr(self, k, None)
        return self

    def _host(self, value, what):
        if value is None:
            raise AttributeError(f"this {type(self).__name__} was rebuilt from its PyTree leaves (e.g. inside jit) "
                                 f"and has no {what}: use the model you built or loaded")
        return value

    @property
    def skeleton(self):
        """The skeleton the model renders on: host side only."""
        return self._host(self._skeleton, "skeleton")

    @property
    def layout(self):
        """The pose layout (:class:`~hgp_ppl.pose.PoseLayout`): host side only."""
        return self._host(self._layout, "pose layout")

    def with_observation_model(self, observation_model):
        """The same trained model with another observation model (shares arrays)."""
        other = copy.copy(self)
        other.observation_model = observation_model
        return other

    def markers_batch(self, poses):
        """:meth:`markers` of poses (..., 50) -> (..., 15, 3) mm, compiled with the
        model as its argument (op by op, the kinematics of a batch took seconds
        to dispatch), in blocks of :data:`MARKER_BLOCK` poses, the last one
        padded: one compiled program serves every batch shape (a run scores
        chunks, the last chunk, all frames, the truth: each shape compiled on
        its own was a third of a first ``estimate``).  Inside ``jit`` (traced
        poses) it is one vmap."""
        if isinstance(poses, jax.core.Tracer):
            return _markers_batch(self, poses)
        poses = jnp.asarray(poses)
        flat = poses.reshape((-1, poses.shape[-1]))
        n = flat.shape[0]
        if n == 0:
            return jnp.zeros(poses.shape[:-1] + (len(MARKER_NAMES), 3), poses.dtype)
        blocks = []
        for lo in range(0, n, MARKER_BLOCK):
            block = flat[lo:lo + MARKER_BLOCK]
            k = block.shape[0]
            if k < MARKER_BLOCK:  # padded with copies of the last pose, dropped again
                block = jnp.concatenate([block, jnp.broadcast_to(block[-1:], (MARKER_BLOCK - k, block.shape[1]))])
            blocks.append(np.asarray(_markers_batch(self, block))[:k])
        out = np.concatenate(blocks)
        return jnp.asarray(out.reshape(poses.shape[:-1] + out.shape[-2:]))

    def markers(self, pose):
        """The shared kinematics: pose (50,) -> 15 markers (15, 3) in mm, zero root."""
        pose = jnp.asarray(pose)
        # A gather (channel <- pose entry, 0 where the pose has none), not a
        # scatter: under vmap a scatter runs element by element on CPU.
        source = np.zeros(self.num_kinematic_channels, int)
        source[np.asarray(self.kinematic_index)] = np.arange(len(self.kinematic_index)) + 1
        padded = jnp.concatenate([jnp.zeros(pose.shape[:-1] + (1,), pose.dtype), pose], -1)
        return markers(self.kinematics, padded[..., source])


class ComponentTarget:
    """A model given one mixture component (activity), as a plain target (see
    :mod:`samplers.base`): the PyTree plumbing and the log-density its
    subclasses share.  A subclass gives ``sample_prior``, ``log_prior``,
    ``log_likelihood`` and ``decode``, and registers itself as a PyTree."""

    def __init__(self, model, activity):
        self.model, self.activity = model, activity

    def tree_flatten(self):
        """PyTree leaves ``(model, activity)``; no static data."""
        return (self.model, self.activity), None

    @classmethod
    def tree_unflatten(cls, _, children):
        """Rebuild from :meth:`tree_flatten`'s output."""
        return cls(*children)

    def logdensity(self, position, observation):
        """``log_prior + log_likelihood`` of ``position`` for ``observation``: a scalar."""
        return self.log_prior(position) + self.log_likelihood(position, observation)


class TreeComponentTarget(ComponentTarget):
    """A component of a model whose prior depends on the activity through
    ``model.sample(key, activity)`` and ``model.log_prior_given(position,
    activity)``, and whose likelihood and decoding do not (the H-GPLVM and its
    backed-off targets).  Subclasses only register themselves as PyTrees."""

    def sample_prior(self, rng_key) -> dict:
        """One prior draw given the activity: ``model.sample(rng_key, activity)``."""
        return self.model.sample(rng_key, self.activity)

    def log_prior(self, position: dict):
        """The log prior of ``position`` given the activity."""
        return self.model.log_prior_given(position, self.activity)

    def log_likelihood(self, position: dict, observation):
        """The model's log-likelihood (independent of the activity)."""
        return self.model.log_likelihood(position, observation)

    def decode(self, position: dict):
        """The model's decoding of ``position`` to a pose (50,) in degrees."""
        return self.model.decode(position)


#: Poses per compiled call of :meth:`PyTreeModel.markers_batch` (a few ms of kinematics on a CPU).
MARKER_BLOCK = 1024


@jax.jit
def _markers_batch(model, poses):
    flat = poses.reshape((-1, poses.shape[-1]))
    out = jax.vmap(model.markers)(flat)
    return out.reshape(poses.shape[:-1] + out.shape[-2:])
