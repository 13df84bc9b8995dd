"""Small targets with known posteriors: they implement the target interface
(``samplers.base.Target``) alone, no tree and no conditionals.

A toy's position is a point x in 2-D and its "pose" is that point.  The prior
is a wide Gaussian N(0, prior_var I); the likelihood is Gaussian
N(obs | x, lik_var I) or, for the bimodal toy, a two-component mixture.  The
posterior of the Gaussian toy is Gaussian with closed-form mean and
covariance.  :class:`TwoRootToy` is a mixture target with two components
whose priors sit left and right of the origin.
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
    """The Gaussian (or, with ``modes``, bimodal) toy target."""

    def __init__(self, prior_var=4.0, lik_var=0.25, modes=None, centre=(0.0, 0.0)):
        self.prior_var, self.lik_var = float(prior_var), float(lik_var)
        self.modes = None if modes is None else jnp.asarray(modes, dtype=jnp.float32)
        self.centre = jnp.asarray(centre, jnp.float32)

    def sample_prior(self, rng_key):
        return self.centre + jnp.sqrt(self.prior_var) * jax.random.normal(rng_key, (2,))

    def log_prior(self, x):
        return -0.5 * jnp.sum((x - self.centre) ** 2) / self.prior_var - jnp.log(2 * jnp.pi * self.prior_var)

    def log_likelihood(self, x, observation):
        if self.modes is None:
            return -0.5 * jnp.sum((x - observation.points[0]) ** 2) / self.lik_var
        d2 = jnp.sum((x[None] - self.modes) ** 2, -1)
        return jax.scipy.special.logsumexp(-0.5 * d2 / self.lik_var) - jnp.log(self.modes.shape[0])

    def decode(self, x):
        return x

    def logdensity(self, x, observation):
        return self.log_prior(x) + self.log_likelihood(x, observation)

    def posterior_moments(self, obs_point):
        """Closed-form posterior mean and covariance of the Gaussian toy."""
        precision = 1 / self.prior_var + 1 / self.lik_var
        mean = (np.asarray(obs_point) / self.lik_var + np.asarray(self.centre) / self.prior_var) / precision
        return mean, np.eye(2) / precision


class TwoRootToy:
    """A two-component mixture target: the Gaussian toy with its prior centred
    at (−2, 0) (component 0) or (+2, 0) (component 1)."""

    num_components = 2

    def __init__(self, prior_var=1.0, lik_var=0.25):
        self._parts = (ToyModel(prior_var, lik_var, centre=(-2.0, 0.0)),
                       ToyModel(prior_var, lik_var, centre=(2.0, 0.0)))

    def component(self, index):
        if isinstance(index, int):
            return self._parts[index]
        return _Switch(self._parts, index)


class _Switch:
    """Component ``index`` (traced) of a list of toys that differ only in their prior centre."""

    def __init__(self, parts, index):
        self.part = ToyModel(parts[0].prior_var, parts[0].lik_var,
                             centre=jnp.stack([p.centre for p in parts])[index])

    def __getattr__(self, name):
        return getattr(self.part, name)


class ShiftToy:
    """A target whose position is a dict: the Gaussian toy's point ``x`` plus a
    scalar ``shift`` of its first coordinate, with its own prior N(0, 9).  The
    point seen is (x0 + shift, x1) + N(0, 0.25 I), so the posterior is Gaussian
    over (x0, x1, shift), in closed form (:meth:`posterior_moments`)."""

    prior_var, shift_var, lik_var = 4.0, 9.0, 0.25

    def sample_prior(self, rng_key):
        kx, ks = jax.random.split(rng_key)
        return {"x": np.sqrt(self.prior_var) * jax.random.normal(kx, (2,)),
                "shift": np.sqrt(self.shift_var) * jax.random.normal(ks, ())}

    def log_prior(self, p):
        return (-0.5 * jnp.sum(p["x"] ** 2) / self.prior_var - jnp.log(2 * jnp.pi * self.prior_var)
                - 0.5 * p["shift"] ** 2 / self.shift_var - 0.5 * jnp.log(2 * jnp.pi * self.shift_var))

    def log_likelihood(self, p, observation):
        seen = p["x"].at[0].add(p["shift"])
        return -0.5 * jnp.sum((seen - observation.points[0]) ** 2) / self.lik_var

    def decode(self, p):
        return p["x"]

    def posterior_moments(self, point):
        """Mean and covariance over (x0, x1, shift)."""
        A = np.array([[1.0, 0.0, 1.0], [0.0, 1.0, 0.0]])
        precision = np.diag([1 / self.prior_var, 1 / self.prior_var, 1 / self.shift_var]) + A.T @ A / self.lik_var
        cov = np.linalg.inv(precision)
        return cov @ (A.T @ np.asarray(point) / self.lik_var), cov


def toy_observation(point):
    return ToyObservation(jnp.asarray(point, jnp.float32)[None, :], jnp.ones(1))
