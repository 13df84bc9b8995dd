"""Samplers' answers as ArviZ ``InferenceData``, and what they cost.

- :func:`to_inference_data` turns any sampler's :class:`~samplers.base.Result`
  into an ``arviz.InferenceData``:

  * an **ensemble chain** (emcee: ``result.info.chain``, the walkers after
    every step) becomes ``posterior`` with the walkers as chains and the steps
    as draws, so ``arviz.ess`` and ``arviz.rhat`` apply; ``sample_stats``
    holds each walker's log-density (``lp``) and whether its proposal was
    accepted, ``constant_data`` each walker's activity;
  * a **weighted particle set** (APF, SMC, or emcee's final walkers with
    ``chain=False``) becomes one chain of N draws: resampled to equal
    weights (systematic resampling, ``resample=True``, the default) or kept
    as is with the normalised weights in ``sample_stats.weight`` (ArviZ's
    own statistics ignore that weight).

  The ``posterior`` has one variable per latent node (``<node>_dim`` for its
  coordinates), ``activity``, and ``pose``: the decoded pose (for the chain,
  only when ``model`` is given).

- :func:`evaluations` is the number of log-density (or log-likelihood)
  evaluations a result spent, summed over frames.

ArviZ (0.23, the ``InferenceData`` API) is imported when first needed.
"""

from __future__ import annotations

import warnings

import jax
import jax.numpy as jnp
import numpy as np

from . import resampling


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


def _latent_names(trace, model):
    """The trace's continuous entries: the model's nodes in order, then any others."""
    first = tuple(model.node_names) if model is not None else ()
    return first + tuple(k for k in trace if k != "activity" and k not in first)


def _dims(names, extra=()):
    return {n: list(extra) + [f"{n}_dim"] for n in names}


def to_inference_data(result, model=None, *, frame: int | None = None, chain: bool | None = None,
                      resample: bool = True, rng_key=None, activity: int | None = None):
    """``result`` (a sampler's Result, one frame or ``frame=i`` of several) as InferenceData.

    ``chain``: use the ensemble chain in ``result.info.chain`` (default: when
    there is one).  ``activity``: keep only the walkers of that activity (the
    chain view; walkers of different roots explore different spaces, and
    R-hat across them means nothing).  ``resample``/``rng_key``: for a
    weighted particle set, resample to equal weights with this key (default
    ``PRNGKey(0)``).  ``model``: names the nodes and decodes the chain's poses.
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


def _chain_data(result, model, activity, attrs):
    az = _arviz()
    info = result.info
    trace = {k: np.asarray(v) for k, v in info.chain.items()}  # (S, W, ...)
    walker_act = trace["activity"][0]
    keep = np.ones(walker_act.shape[0], bool) if activity is None else walker_act == activity
    if not keep.any():
        raise ValueError(f"no walkers of activity {activity}")
    names = _latent_names(trace, model)
    posterior = {n: np.swapaxes(trace[n][:, keep], 0, 1) for n in names}  # (W, S, q)
    dims = _dims(names)
    if model is not None:
        S, W = trace[names[0]].shape[0], int(keep.sum())
        flat = {k: jnp.asarray(v[:, keep].reshape((S * W,) + v.shape[2:])) for k, v in trace.items()}
        poses = np.asarray(jax.jit(jax.vmap(model.decode))(flat)).reshape(S, W, -1)
        posterior["pose"] = np.swapaxes(poses, 0, 1)
        dims["pose"] = ["pose_dim"]
    stats = {"lp": np.swapaxes(np.asarray(info.log_prob)[:, keep], 0, 1),
             "accepted": np.swapaxes(np.asarray(info.accepted)[:, keep], 0, 1)}
    with warnings.catch_warnings():
        # ArviZ guesses a transposed array when chains outnumber draws, as
        # ensembles' walkers often do; the layout here is (chain, draw) by construction.
        warnings.filterwarnings("ignore", message="More chains", category=UserWarning)
        idata = az.from_dict(posterior=posterior, sample_stats=stats,
                             constant_data={"walker_activity": walker_act[keep]},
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
    trace = {k: np.asarray(v)[idx] for k, v in result.particles.items()}
    names = _latent_names(trace, model)
    posterior = {k: trace[k][None] for k in names}
    posterior["activity"] = trace["activity"][None]
    posterior["pose"] = np.asarray(result.poses)[idx][None]
    dims = {**_dims(names), "pose": ["pose_dim"]}
    weight = np.full(n, 1.0 / n) if resample else np.asarray(w)
    stats = {"weight": weight[None], "particle": idx[None]}
    attrs = {**attrs, "resampled": int(resample)}
    return _with_attrs(az.from_dict(posterior=posterior, sample_stats=stats, dims=dims), attrs)
