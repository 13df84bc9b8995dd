"""Small models that speak the sampler protocol, with known posteriors.

A toy has one root node with a 2-D latent and nothing below it: the "pose"
is the latent itself and its one "marker" is that point.  The prior is a wide
Gaussian N(0, prior_var I); the likelihood is Gaussian N(obs | x, lik_var I)
or, for the bimodal toy, a two-component mixture.  The posterior of the
Gaussian toy is Gaussian with closed-form mean and covariance.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np


class ToyObservation(NamedTuple):
    points: jax.Array  # (1, 2)
    mask: jax.Array  # (1,)


class ToyModel:
    node_names = ("root",)
    root = "root"
    leaves = ("root",)
    levels = (("root",),)
    activities = ("toy",)
    markers_of = {"root": (0,)}

    def __init__(self, prior_var=4.0, lik_var=0.25, modes=None):
        self.prior_var, self.lik_var = float(prior_var), float(lik_var)
        self.modes = None if modes is None else jnp.asarray(modes, dtype=jnp.float32)
        g = np.linspace(-4, 4, 9)
        self._grid = jnp.asarray(np.stack(np.meshgrid(g, g), -1).reshape(-1, 2), jnp.float32)

    def parent(self, node):
        return None

    def children(self, node):
        return ()

    def latent_dim(self, node):
        return 2

    def root_training_latents(self):
        return self._grid, jnp.zeros(self._grid.shape[0], jnp.int32)

    def training_trace(self, i):
        return {"root": self._grid[i], "activity": jnp.asarray(0, jnp.int32)}

    def conditional(self, node, parent_latent, activity=0):
        raise ValueError("the toy's root has no parent")

    def descend(self, trace, frontier=None):
        return dict(trace)

    def decode(self, trace):
        return trace["root"]

    def markers(self, pose):
        return pose[None, :]

    def log_prior(self, trace):
        x = trace["root"]
        return -0.5 * jnp.sum(x**2) / self.prior_var - jnp.log(2 * jnp.pi * self.prior_var)

    def log_likelihood(self, marker_positions, observation, trace=None):
        x = marker_positions[0]
        if self.modes is None:
            return -0.5 * jnp.sum((x - observation.points[0]) ** 2) / self.lik_var
        d2 = jnp.sum((x[None] - self.modes) ** 2, -1)
        return jax.scipy.special.logsumexp(-0.5 * d2 / self.lik_var) - jnp.log(self.modes.shape[0])

    def logdensity(self, trace, observation):
        return self.log_prior(trace) + self.log_likelihood(self.markers(self.decode(trace)), observation, trace)

    def posterior_moments(self, obs_point):
        """Closed-form posterior mean and covariance of the Gaussian toy."""
        precision = 1 / self.prior_var + 1 / self.lik_var
        return np.asarray(obs_point) / self.lik_var / precision, np.eye(2) / precision


class TwoRootToy(ToyModel):
    """The Gaussian toy with two "activities": the grid's first 40 rows tagged 0, the rest 1."""

    activities = ("left", "right")

    def root_training_latents(self):
        return self._grid, (jnp.arange(self._grid.shape[0]) >= 40).astype(jnp.int32)

    def training_trace(self, i):
        return {"root": self._grid[i], "activity": jnp.asarray(int(i >= 40), jnp.int32)}


def toy_observation(point):
    return ToyObservation(jnp.asarray(point, jnp.float32)[None, :], jnp.ones(1))
