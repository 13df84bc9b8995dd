"""Samplers' answers as ArviZ ``InferenceData``, and what they cost.

- :func:`to_inference_data` turns any sampler's :class:`~samplers.base.Result`
  into an ``arviz.InferenceData``:

  * an **ensemble chain** (emcee: ``result.info.chain``, the walkers after
    every step) becomes ``posterior`` with the walkers as chains and the steps
    as draws, so ``arviz.ess`` and ``arviz.rhat`` apply; ``sample_stats``
    holds each walker's log-density (``lp``) and whether its proposal was
    accepted, ``constant_data`` each walker's activity (its mixture
    component, ``result.components``: fixed over the steps);
  * a **weighted particle set** (APF, SMC, or emcee's final walkers with
    ``chain=False``) becomes one chain of N draws: resampled to equal
    weights (systematic resampling, ``resample=True``, the default) or kept
    as is with the normalised weights in ``sample_stats.weight`` (ArviZ's
    own statistics ignore that weight).

  The ``posterior`` has one variable per entry of the position (for the
  H-GPLVM, a dict: every latent node, the model's nodes first, then any free
  parameter; ``<name>_dim`` for a vector's coordinates; a target whose
  position is a bare array, such as the toys, has the one variable
  ``position``), for a particle set ``activity`` (each draw's component), and
  ``pose``: the decoded pose (for the chain, only when ``model`` is given,
  each walker decoded by its component of ``model``).

- :func:`evaluations` is the number of log-density (or log-likelihood)
  evaluations a result spent, summed over frames.

ArviZ (0.23, the ``InferenceData`` API) is imported when first needed.
"""

from __future__ import annotations

import warnings

import jax
import jax.numpy as jnp
import numpy as np

from . import base, resampling


def _arviz():
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="ArviZ is undergoing", category=FutureWarning)
        import arviz
    return arviz


def evaluations(result) -> int:
    """Log-density evaluations ``result`` spent (all frames of a ``run_frames`` result)."""
    return int(np.sum(np.asarray(result.logdensity_evaluations)))


def _one_frame(result, frame):
    multi = np.ndim(result.weights) == 2
    if frame is None:
        if multi:
            raise ValueError(f"a run_frames result ({np.shape(result.weights)[0]} frames): pass frame=i")
        return result
    if not multi:
        raise ValueError("frame= given for a one-frame result")
    return jax.tree.map(lambda x: x[frame], result)


_RESERVED = frozenset({"activity", "pose"})


def _variables(positions, model=None) -> dict:
    """A position PyTree with leading axes as named arrays: a dict's entries
    (the model's nodes first, in order, then the others), a bare array as
    ``position``, any other PyTree by its key paths."""
    if isinstance(positions, dict):
        first = tuple(n for n in getattr(model, "nodes", ()) if n in positions)
        names = first + tuple(k for k in positions if k not in first)
        out = {str(k): np.asarray(positions[k]) for k in names}
    elif not jax.tree_util.treedef_is_leaf(jax.tree.structure(positions)):
        paths = jax.tree_util.tree_flatten_with_path(positions)[0]
        out = {"_".join(str(getattr(k, "key", getattr(k, "name", getattr(k, "idx", k)))) for k in path):
               np.asarray(v) for path, v in paths}
    else:
        return {"position": np.asarray(positions)}
    clash = sorted(set(out) & _RESERVED)
    if clash:
        raise ValueError(f"position entries {clash} clash with the posterior's own variables {sorted(_RESERVED)}")
    return out


def _dims(variables, lead: int) -> dict:
    """ArviZ dims of each variable's trailing (per-draw) axes."""
    out = {}
    for n, v in variables.items():
        extra = v.ndim - lead
        out[n] = [f"{n}_dim"] if extra == 1 else [f"{n}_dim_{i}" for i in range(extra)]
    return out


@jax.jit
def _decode_rows(model, positions, comps):
    return base.decode_particles(base.resolve(model), positions, comps)


def _decode(model, positions, comps):
    """Poses (B, P) of positions (B, ...) with components (B,), the model an
    argument of the compiled decoder (as in the samplers, so the poses round
    as theirs do)."""
    return np.asarray(_decode_rows(base.as_argument(model), positions, jnp.asarray(comps)))


def to_inference_data(result, model=None, *, frame: int | None = None, chain: bool | None = None,
                      resample: bool = True, rng_key=None, activity: int | None = None):
    """``result`` (a sampler's Result, one frame or ``frame=i`` of several) as InferenceData.

    ``chain``: use the ensemble chain in ``result.info.chain`` (default: when
    there is one).  ``activity``: keep only the walkers of that activity
    (mixture component, from ``result.components``; the chain view: walkers
    of different roots explore different spaces, and R-hat across them means
    nothing).  ``resample``/``rng_key``: for a weighted particle set,
    resample to equal weights with this key (default ``PRNGKey(0)``).  ``model``: orders the nodes and decodes the chain's poses.
    """
    result = _one_frame(result, frame)
    has_chain = hasattr(result.info, "chain")
    chain = has_chain if chain is None else chain
    if chain and not has_chain:
        raise ValueError("this result keeps no chain (only emcee's does): use chain=False")
    attrs = {"logdensity_evaluations": evaluations(result)}
    if chain:
        return _chain_data(result, model, activity, attrs)
    return _particle_data(result, model, resample, rng_key, attrs)


def _with_attrs(idata, attrs):
    for group in ("posterior", "sample_stats"):
        getattr(idata, group).attrs.update(attrs)
    return idata


def _components(result, n: int) -> np.ndarray:
    comps = getattr(result, "components", None)
    return np.zeros(n, np.int32) if comps is None else np.asarray(comps).astype(np.int32)


def _chain_data(result, model, activity, attrs):
    az = _arviz()
    info = result.info
    chain = _variables(jax.tree.map(np.asarray, info.chain), model)  # (S, W, ...)
    S, W = next(iter(chain.values())).shape[:2]
    walker_comp = _components(result, W)  # constant over the steps
    keep = np.ones(W, bool) if activity is None else walker_comp == activity
    if not keep.any():
        raise ValueError(f"no walkers of activity {activity}")
    posterior = {n: np.swapaxes(v[:, keep], 0, 1) for n, v in chain.items()}  # (W, S, ...)
    dims = _dims(posterior, 2)
    if model is not None:
        K = int(keep.sum())
        flat = jax.tree.map(lambda v: jnp.asarray(np.asarray(v)[:, keep].reshape((S * K,) + v.shape[2:])),
                            info.chain)
        poses = _decode(model, flat, np.tile(walker_comp[keep], S)).reshape(S, K, -1)
        posterior["pose"] = np.swapaxes(poses, 0, 1)
        dims["pose"] = ["pose_dim"]
    stats = {"lp": np.swapaxes(np.asarray(info.log_prob)[:, keep], 0, 1),
             "accepted": np.swapaxes(np.asarray(info.accepted)[:, keep], 0, 1)}
    with warnings.catch_warnings():
        # ArviZ guesses a transposed array when chains outnumber draws, as
        # ensembles' walkers often do; the layout here is (chain, draw) by construction.
        warnings.filterwarnings("ignore", message="More chains", category=UserWarning)
        idata = az.from_dict(posterior=posterior, sample_stats=stats,
                             constant_data={"walker_activity": walker_comp[keep]},
                             dims={**dims, "walker_activity": ["chain"]})
    return _with_attrs(idata, attrs)


def _particle_data(result, model, resample, rng_key, attrs):
    az = _arviz()
    w = jnp.asarray(result.weights)
    n = w.shape[0]
    w = w / jnp.sum(w)
    idx = jnp.arange(n)
    if resample:
        key = jax.random.PRNGKey(0) if rng_key is None else rng_key
        idx = resampling.systematic(key, w, n)
    idx = np.asarray(idx)
    posterior = {k: v[idx][None] for k, v in _variables(jax.tree.map(np.asarray, result.particles), model).items()}
    dims = {**_dims(posterior, 2), "pose": ["pose_dim"]}
    posterior["activity"] = _components(result, n)[idx][None]
    posterior["pose"] = np.asarray(result.poses)[idx][None]
    weight = np.full(n, 1.0 / n) if resample else np.asarray(w)
    stats = {"weight": weight[None], "particle": idx[None]}
    attrs = {**attrs, "resampled": int(resample)}
    return _with_attrs(az.from_dict(posterior=posterior, sample_stats=stats, dims=dims), attrs)
