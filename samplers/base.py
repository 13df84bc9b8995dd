"""The plug between models and samplers: two small interfaces, a result, a registry.

Nothing in ``samplers/`` imports ``hgp_ppl``: a sampler sees a model only
through these interfaces, and a model is anything that implements them.

**Target** (:class:`Target`) — all a generic sampler (emcee, SMC, NUTS, yours)
needs.  A *position* is a PyTree of arrays (for the H-GPLVM, a dict of every
node's latent point, plus any free parameters of the observation model).

- ``sample_prior(rng_key) -> position``: one draw from the prior;
- ``log_prior(position) -> scalar``;
- ``log_likelihood(position, observation) -> scalar``;
- ``decode(position) -> pose``: what is scored (a pose vector).

The log-density is ``log_prior + log_likelihood`` (:func:`logdensity`).  A
target whose prior is a mixture over a discrete choice (the H-GPLVM's
activities: one root per training activity) says so with ``num_components``
and ``component(index) -> Target``, the target given that choice (``index``
may be a traced integer, so a batch of particles can each hold their own);
the mixture's weights are equal.  Generic samplers run on
:func:`components` (a plain target is its own single component) and never
look inside positions for the choice.

**Hierarchy** (:class:`Hierarchy`) — the extra that back-off samplers (the
APF) need: the static tree (``nodes``, ``parent``, ``children``, ``levels``),
each node's Gaussian conditional given its parent (``conditional``), one
top-down traversal of the tree (``walk(positions, components, visit, carry,
batched=...)``: for every node below the root, parents first, ``positions[node],
carry = visit(node, mean, var, positions, carry)`` with the node's conditional
``mean, var`` given its parent's current value; the model derives its own
sampling, prior and descent from it too), root draws (``sample_roots``), which nodes a
search may descend below for an observation (``searchable``), and the
position entries that are not tree nodes (``free_parameters``: name ->
dispersion sd).  :func:`flat_hierarchy` turns any target into a one-node
hierarchy, so the APF runs on targets without a tree.

**Samplers** come in three layers, as in BlackJAX: ``init(...)`` (a state),
``build_kernel(config...) -> kernel(rng_key, state, model) -> (state, info)``
(configuration closed over; the model is an *argument*, a PyTree, so one
compiled kernel serves every model of the same shapes), and a top-level
factory ``make(model, **options) -> Sampler`` registered by name.  A
:class:`Sampler` has

- ``init(rng_key, observation) -> state`` and ``step(rng_key, state) ->
  (state, info)``;
- ``run(rng_key, observation) -> Result``: the whole search for one frame;
- ``run_frames(rng_keys, observations) -> Result``: independent frames, one
  key per frame (:func:`frame_keys`), a leading frame axis on every field.

A factory may carry ``budget_options(model, *, particles, layers) -> dict``
(see :func:`budget_options`): how it spends the budget of an APF with that
many particles and layers.  Factories are registered by name
(:func:`register`, :func:`get`); third-party packages add theirs through the
``hgp_ppl.samplers`` entry-point group.
"""

from __future__ import annotations

import collections
import functools
from collections.abc import Callable
from typing import Any, ClassVar, NamedTuple, Protocol, runtime_checkable

import jax
import jax.numpy as jnp

ENTRY_POINT_GROUP = "hgp_ppl.samplers"


# ---------------------------------------------------------------- interfaces


@runtime_checkable
class Target(Protocol):
    """What a generic sampler may ask of a model (see the module docstring)."""

    def sample_prior(self, rng_key) -> Any:
        """One draw from the prior: a position PyTree (must be traceable: ``vmap``, ``jit``)."""
        ...
    def log_prior(self, position) -> jax.Array:
        """The log prior density of ``position``: a scalar."""
        ...
    def log_likelihood(self, position, observation) -> jax.Array:
        """The log-likelihood of ``observation`` given ``position``: a scalar."""
        ...
    def decode(self, position) -> jax.Array:
        """The pose vector (P,) that ``position`` describes: what is scored."""
        ...


@runtime_checkable
class Hierarchy(Protocol):
    """What a back-off sampler may ask of a model on top of :class:`Target`."""

    nodes: tuple[str, ...]  # top-down, the root first
    levels: tuple[tuple[str, ...], ...]  # nodes by depth; levels[0] == (root,)
    free_parameters: dict  # position entries that are not nodes: name -> dispersion sd
    num_components: int

    def parent(self, node: str) -> str | None:
        """The parent of ``node`` (``None`` for the root)."""
        ...
    def children(self, node: str) -> tuple[str, ...]:
        """The children of ``node``, in a fixed order (``()`` for a leaf)."""
        ...
    def latent_dim(self, node: str) -> int:
        """The dimension q of ``node``'s latent space (its value in a position is (q,))."""
        ...
    def conditional(self, node: str, parent_latent, component) -> tuple[jax.Array, jax.Array]:
        """The Gaussian conditional of ``node`` given its parent's latent
        ``parent_latent`` under mixture component ``component`` (may be traced):
        ``(mean, var)``, each (q,): the mean and the per-dimension variance."""
        ...
    def walk(self, positions, components, visit, carry=None, *, batched: bool = False):
        """One top-down traversal: for every node below the root, parents first,
        ``positions[node], carry = visit(node, mean, var, positions, carry)`` with
        ``mean, var`` the node's conditional given its parent's current value
        (``batched``: every entry has a leading particle axis, ``components`` (N,));
        returns ``(positions, carry)``."""
        ...
    def sample_roots(self, rng_key, num: int, sd) -> tuple[jax.Array, jax.Array]:
        """``num`` root draws (``sd``: their dispersion, which an implementation may
        ignore) and each draw's mixture component: ``(roots (num, ...), components (num,) int32)``."""
        ...
    def searchable(self, observation) -> dict:
        """For each node, whether a search may descend below it for
        ``observation``: ``{node: bool scalar}`` (False where its children move only missing markers)."""
        ...


def logdensity(target, position, observation):
    """``log_prior + log_likelihood``: the one log-density every sampler targets."""
    return target.log_prior(position) + target.log_likelihood(position, observation)


def num_components(target) -> int:
    """How many mixture components ``target`` has: its ``num_components``, else 1."""
    return int(getattr(target, "num_components", 1))


def component(target, index):
    """The target given mixture component ``index`` (a plain target: itself)."""
    return target.component(index) if hasattr(target, "component") else target


def components(target) -> tuple:
    """The mixture components of ``target``, one target each (equal weights)."""
    return tuple(component(target, a) for a in range(num_components(target)))


class _Flat:
    """A one-node hierarchy over a whole target (see :func:`flat_hierarchy`)."""

    nodes = ("position",)
    levels = (("position",),)
    free_parameters: ClassVar[dict] = {}

    def __init__(self, target):
        self.target = target
        self.num_components = num_components(target)

    def parent(self, node):
        return None

    def children(self, node):
        return ()

    def latent_dim(self, node):
        raise ValueError("a flat hierarchy's one node is the whole position, a PyTree")

    def conditional(self, node, parent_latent, component):
        raise ValueError("a flat hierarchy has one node: nothing below it")

    def walk(self, positions, components, visit, carry=None, *, batched=False):
        return dict(positions), carry

    def sample_roots(self, rng_key, num, sd):
        """Prior draws (``sd`` unused: the prior sets the spread), components uniform."""
        k_comp, k_draw = jax.random.split(rng_key)
        comp = jax.random.randint(k_comp, (num,), 0, self.num_components)
        draws = jax.vmap(lambda k, c: component(self.target, c).sample_prior(k))(
            jax.random.split(k_draw, num), comp)
        return draws, comp

    def searchable(self, observation):
        return {"position": jnp.asarray(True)}


def flat_hierarchy(target):
    """``target`` as a one-node hierarchy whose node ``"position"`` is the
    whole position: the APF on it anneals and disperses, nothing to back off."""
    return _Flat(target)


def positions_of(hierarchy, particles):
    """The target's positions held by a hierarchy's particles: the same dict
    for a model's own hierarchy, the one node's value for a flat one."""
    return particles["position"] if isinstance(hierarchy, _Flat) else particles


def as_hierarchy(model):
    """``model`` if it is a :class:`Hierarchy`, else :func:`flat_hierarchy` of it."""
    return model if isinstance(model, Hierarchy) else flat_hierarchy(model)


# ---------------------------------------------------------------- models as jit arguments


class _Identity:
    """Hashes and compares a Python object by identity (a static jit argument)."""

    def __init__(self, obj):
        self.obj = obj

    def __hash__(self):
        return id(self.obj)

    def __eq__(self, other):
        return isinstance(other, _Identity) and other.obj is self.obj


@jax.tree_util.register_pytree_node_class
class _Closed:
    """A model that is not a PyTree, carried through ``jit`` as static data."""

    def __init__(self, key: _Identity):
        self.key = key

    def tree_flatten(self):
        return (), self.key

    @classmethod
    def tree_unflatten(cls, key, _):
        return cls(key)


def as_argument(model):
    """``model`` ready to be passed into a jitted function: as it is if it is a
    PyTree (one compilation for every model of the same shapes), else wrapped
    as static data (one compilation per model object).  :func:`resolve` undoes it."""
    leaves = jax.tree.leaves(model)
    if len(leaves) == 1 and leaves[0] is model:
        return _Closed(_Identity(model))
    return model


def resolve(model):
    """The model :func:`as_argument` wrapped."""
    return model.key.obj if isinstance(model, _Closed) else model


# ---------------------------------------------------------------- results


class Result(NamedTuple):
    """A sampler's answer for one frame (or, from ``run_frames``, for each).

    ``particles``: position PyTree with a leading particle axis (N, ...);
    ``weights``: normalised (N,); ``poses``: the decoded poses (N, P);
    ``expected_pose``: Σ πₙ xₙ in pose space (P,);
    ``info``: per-step diagnostics (PyTree with a leading step axis);
    ``logdensity_evaluations``: how many log-density (or log-likelihood)
    evaluations were spent; ``components``: (N,) int, the mixture component
    (activity) of each particle.
    """

    particles: Any
    weights: jax.Array
    poses: jax.Array
    expected_pose: jax.Array
    info: Any
    logdensity_evaluations: jax.Array
    components: jax.Array


# The result's types have names that jax.export can serialise (samplers.sharding).
jax.export.register_namedtuple_serialization(Result, serialized_name="samplers.base.Result")


class Sampler(NamedTuple):
    """A sampler bound to a model (what a factory ``make(model, **options)`` returns).

    ``name``: the registered name; ``init(rng_key, observation) -> state``;
    ``step(rng_key, state) -> (state, info)``; ``run(rng_key, observation) ->``
    :class:`Result` for one frame; ``run_frames(rng_keys, observations) ->``
    :class:`Result` with a leading frame axis on every field."""

    name: str
    init: Callable
    step: Callable
    run: Callable
    run_frames: Callable


def expected_pose(poses, weights):
    """The weighted mean pose (P,) of ``poses`` (N, P) with normalised ``weights`` (N,)."""
    return jnp.sum(weights[:, None] * poses, axis=0)


def decode_particles(model, particles, comps):
    """Poses (N, P) of particles (N, ...) with components (N,)."""
    return jax.vmap(lambda x, c: component(model, c).decode(x))(particles, comps)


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


def num_frames(observations) -> int:
    """The number of frames in ``observations``: the leading axis of its first leaf."""
    return jax.tree.leaves(observations)[0].shape[0]


# ---------------------------------------------------------------- tracing

#: How often each counted function has been traced (compiled) in this process.
TRACES: collections.Counter = collections.Counter()


def counted(name: str):
    """Count the traces of a function to be jitted: its Python body runs once
    per compilation, so ``TRACES[name]`` says how often it was compiled."""

    def wrap(fn):
        @functools.wraps(fn)
        def inner(*args, **kwargs):
            TRACES[name] += 1
            return fn(*args, **kwargs)

        return inner

    return wrap


# ---------------------------------------------------------------- registry

_REGISTRY: dict[str, Callable[..., Sampler]] = {}
_LAZY: dict[str, str] = {  # built-ins, imported on first use
    "apf": "samplers.apf:make",
    "emcee": "samplers.emcee:make",
    "smc": "samplers.smc:make",
    "nuts": "samplers.mcmc:make_nuts",
    "mala": "samplers.mcmc:make_mala",
}


def register(name: str, factory: Callable[..., Sampler]) -> None:
    """Make ``factory(model, **options) -> Sampler`` available as ``name``."""
    _REGISTRY[name] = factory


def unregister(name: str) -> None:
    """Forget ``name`` (a built-in or entry point is found again on next use)."""
    _REGISTRY.pop(name, None)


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


def origin(name: str) -> str:
    """Where sampler ``name`` comes from: ``"built-in (samplers.apf:make)"``,
    ``"entry point (module:attr, from DIST)"`` or ``"registered in this process"``."""
    if name in _REGISTRY and name not in _LAZY and name not in _entry_points():
        return "registered in this process"
    if name in _LAZY:
        return f"built-in ({_LAZY[name]})"
    ep = _entry_points()[name]
    dist = getattr(getattr(ep, "dist", None), "name", None)
    return f"entry point ({ep.value}{', from ' + dist if dist else ''})"


def options_of(name: str) -> list[tuple[str, object]]:
    """Sampler ``name``'s options and their defaults: its factory's keyword
    arguments, and the fields of the config dataclass it takes (``config=``)."""
    import dataclasses
    import inspect

    factory = get(name)
    try:
        sig = inspect.signature(factory, eval_str=True)
    except (NameError, TypeError, ValueError):  # an annotation that does not evaluate here
        sig = inspect.signature(factory)
    out = []
    for p in list(sig.parameters.values())[1:]:  # the first is the model
        if p.kind in (p.VAR_KEYWORD, p.VAR_POSITIONAL):
            continue
        kinds = getattr(p.annotation, "__args__", (p.annotation,))
        config = next((k for k in kinds if dataclasses.is_dataclass(k)), None)
        if p.name == "config" and config is not None:
            fixed = {"kind"}  # chosen by the registered name (nuts, mala), not an option
            out.extend((f.name, f.default) for f in dataclasses.fields(config)
                       if f.default is not dataclasses.MISSING and f.name not in fixed)
        else:
            out.append((p.name, None if p.default is p.empty else p.default))
    return out


def make(name: str, model, **options) -> Sampler:
    """Build the sampler ``name`` for ``model``."""
    return get(name)(model, **options)


class BudgetError(ValueError):
    """A sampler cannot spend the budget it was given."""


def budget_options(name: str, model, *, particles: int | None = None, layers: int | None = None) -> dict:
    """The options of sampler ``name`` for the budget of an APF with
    ``particles`` × ``layers`` log-density evaluations per frame (None: the
    sampler's defaults).

    Each sampler translates the budget itself (its factory's
    ``budget_options``, which also says what None means for it); a sampler
    without one runs with its own defaults and refuses an explicit budget
    rather than ignoring it.
    """
    factory = get(name)
    translate = getattr(factory, "budget_options", None)
    if translate is not None:
        return dict(translate(model, particles=particles, layers=layers))
    if particles is None and layers is None:
        return {}
    raise BudgetError(f"sampler {name!r} does not say how to spend a budget of particles × layers "
                      "(its factory has no budget_options); run it without --particles/--layers/--budget")


def describe_budget(name: str, model, options: dict) -> str:
    """How sampler ``name`` with ``options`` spends its log-density evaluations
    per frame, in words (``"emcee: 40 walkers × 12 ensembles × 2 activities = 960
    evaluations per frame"``): its factory's ``describe_budget``, or, for a
    sampler without one, its options as given."""
    describe = getattr(get(name), "describe_budget", None)
    if describe is not None:
        return f"{name}: {describe(model, options)}"
    shown = ", ".join(f"{k}={v}" for k, v in sorted(options.items())) or "its defaults"
    return f"{name}: {shown} (the sampler does not say how many evaluations that is)"
