"""The protocol between a model and its samplers, and the sampler registry.

A sampler sees the model only through :class:`ModelProtocol`: its node
structure, conditionals, log-prior, log-likelihood, decoding and kinematics.
Nothing in ``samplers/`` imports ``hgp_ppl``.

Every sampler is built by a factory ``make(model, **options) -> Sampler``:

- ``init(rng_key, observation) -> state`` and ``step(rng_key, state) ->
  (state, info)`` are pure functions (BlackJAX style): keys go in explicitly,
  the state holds only what the next step needs, the info record holds
  diagnostics;
- ``run(rng_key, observation) -> Result`` runs the whole search for one frame;
- ``run_frames(rng_keys, observations) -> Result`` runs independent frames,
  one key per frame (so a frame's answer does not depend on which other
  frames share its batch; a single key is split, see :func:`frame_keys`),
  batched: a leading frame axis on every field of the result.

Factories are registered by name (:func:`register`, :func:`get`); third-party
packages add theirs through the ``hgp_ppl.samplers`` entry-point group, whose
entries point at a factory.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple, Protocol, runtime_checkable

import jax
import jax.numpy as jnp

ENTRY_POINT_GROUP = "hgp_ppl.samplers"


@runtime_checkable
class ModelProtocol(Protocol):
    """What a sampler may ask of a model."""

    node_names: tuple[str, ...]
    root: str
    leaves: tuple[str, ...]
    levels: tuple[tuple[str, ...], ...]
    activities: tuple[str, ...]
    markers_of: dict[str, tuple[int, ...]]

    def parent(self, node: str) -> str | None: ...
    def children(self, node: str) -> tuple[str, ...]: ...
    def latent_dim(self, node: str) -> int: ...
    def root_training_latents(self) -> tuple[Any, Any]: ...
    def training_trace(self, i: int) -> dict: ...
    def conditional(self, node: str, parent_latent, activity=0): ...
    def descend(self, trace: dict, frontier=None) -> dict: ...
    def decode(self, trace: dict): ...
    def markers(self, pose): ...
    def log_prior(self, trace: dict): ...
    def log_likelihood(self, marker_positions, observation, trace=None): ...
    # Optional: ``particle_parameters(observation) -> {name: (initial, sd)}``,
    # extra per-particle parameters of the observation model (see ``extra_parameters``).
    def logdensity(self, trace: dict, observation): ...


class Result(NamedTuple):
    """A sampler's answer for one frame (or, from ``run_frames``, for each).

    ``particles``: trace PyTree with a leading particle axis (N, ...);
    ``weights``: normalised (N,); ``poses``: the decoded poses (N, P);
    ``expected_pose``: Σ πₙ xₙ in joint-angle space (P,);
    ``info``: per-step diagnostics (PyTree with a leading step axis);
    ``logdensity_evaluations``: how many log-density (or log-likelihood)
    evaluations were spent.
    """

    particles: Any
    weights: jax.Array
    poses: jax.Array
    expected_pose: jax.Array
    info: Any
    logdensity_evaluations: jax.Array


class Sampler(NamedTuple):
    name: str
    init: Callable
    step: Callable
    run: Callable
    run_frames: Callable


def extra_parameters(model, observation) -> dict:
    """The model's extra per-particle parameters for ``observation`` (none if
    it declares none): ``{name: (initial value, dispersion sd)}``."""
    fn = getattr(model, "particle_parameters", None)
    return {} if fn is None else dict(fn(observation))


def expected_pose(poses, weights):
    return jnp.sum(weights[:, None] * poses, axis=0)


def frame_keys(rng_keys, num_frames: int):
    """One key per frame: ``rng_keys`` as given if it holds one per frame, else
    the single key split ``num_frames`` ways."""
    keys = rng_keys if hasattr(rng_keys, "dtype") else jnp.asarray(rng_keys)
    typed = jax.dtypes.issubdtype(keys.dtype, jax.dtypes.prng_key)
    if jnp.ndim(keys) == (0 if typed else 1):
        return jax.random.split(keys, num_frames)
    if keys.shape[0] != num_frames:
        raise ValueError(f"{keys.shape[0]} keys for {num_frames} frames")
    return keys


def run_frames_vmapped(run: Callable) -> Callable:
    """``run_frames`` for a pure-JAX ``run``: one jitted vmap over frames."""
    batched = jax.jit(jax.vmap(run))

    def run_frames(rng_keys, observations):
        return batched(frame_keys(rng_keys, jax.tree.leaves(observations)[0].shape[0]), observations)

    return run_frames


def run_frames_looped(run: Callable) -> Callable:
    """``run_frames`` for a sampler whose ``run`` is not a JAX function."""

    def run_frames(rng_keys, observations):
        out = [run(k, jax.tree.map(lambda x, i=i: x[i], observations)) for i, k in enumerate(rng_keys)]
        return jax.tree.map(lambda *xs: jnp.stack(xs), *out)

    return run_frames


# ---------------------------------------------------------------- registry

_REGISTRY: dict[str, Callable[..., Sampler]] = {}
_LAZY: dict[str, str] = {  # built-ins, imported on first use
    "apf": "samplers.apf:make",
    "emcee": "samplers.emcee:make",
    "smc": "samplers.smc:make",
}


def register(name: str, factory: Callable[..., Sampler]) -> None:
    """Make ``factory(model, **options) -> Sampler`` available as ``name``."""
    _REGISTRY[name] = factory


def _load(target: str) -> Callable[..., Sampler]:
    import importlib

    module, _, attr = target.partition(":")
    return getattr(importlib.import_module(module), attr)


def _entry_points() -> dict[str, Any]:
    from importlib.metadata import entry_points

    return {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}


def available() -> tuple[str, ...]:
    """Names of every registered, built-in and entry-point sampler."""
    return tuple(sorted(set(_REGISTRY) | set(_LAZY) | set(_entry_points())))


def get(name: str) -> Callable[..., Sampler]:
    """The factory registered as ``name``."""
    if name in _REGISTRY:
        return _REGISTRY[name]
    if name in _LAZY:
        factory = _load(_LAZY[name])
    else:
        eps = _entry_points()
        if name not in eps:
            raise KeyError(f"unknown sampler {name!r}; available: {', '.join(available())}")
        factory = eps[name].load()
    _REGISTRY[name] = factory
    return factory


def make(name: str, model, **options) -> Sampler:
    """Build the sampler ``name`` for ``model``."""
    return get(name)(model, **options)
