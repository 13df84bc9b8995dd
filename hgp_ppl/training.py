"""Training the H-GPLVM: PCA initialisation bottom-up, then joint MAP.

Follows §3 of the paper and what GPmat's ``demWalkRun1.m`` pins where the
paper is silent:

- leaves: RBF + bias + white kernels with learned noise, on pose channels
  centred and scaled per channel by their standard deviation (channels that
  do not vary keep scale 1);
- inner nodes and roots: RBF kernels with a fixed, small white noise
  (``inner_noise``) and a fixed negligible bias;
- one root per activity, modelling only that activity's rows of its
  children's latents, with a fixed periodic dynamics prior over the cycle's
  phase ``t = 2π i / N`` (RBF-periodic, variance 1, inverse width 1, plus
  white ``dynamics_noise``);
- PCA initialisation: every latent space is the first ``q`` principal
  components of its outputs, scaled to unit variance (GPmat's ``ppcaEmbed``);
- then all latents and kernel parameters are optimised jointly with L-BFGS,
  in float64 (SciPy's L-BFGS-B on a jitted objective and gradient).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .data import Trial
from .errors import DataError
from .gp import log_marginal_likelihood
from .hierarchy import TreeSpec, cmu_tree
from .kernels import RBFBiasParams, periodic_rbf
from .optimise import minimise
from .state import Activity, FitConfig, TrainedHGPLVM

# ---------------------------------------------------------------- PCA


def pca_embed(Y: np.ndarray, q: int) -> np.ndarray:
    """First ``q`` principal components of ``Y``, each scaled to unit variance."""
    Yc = Y - Y.mean(0)
    U, _, _ = np.linalg.svd(Yc, full_matrices=False)
    X = U[:, :q] * np.sqrt(Y.shape[0])
    if X.shape[1] < q:  # fewer outputs than latent dims
        X = np.concatenate([X, np.zeros((Y.shape[0], q - X.shape[1]))], axis=1)
    # Fix the sign so the largest loading is positive: deterministic output.
    signs = np.sign(X[np.argmax(np.abs(X), axis=0), np.arange(q)])
    return X * np.where(signs == 0, 1.0, signs)


# ---------------------------------------------------------------- training


def _leaf_data(tree: TreeSpec, layout_names: tuple[str, ...], poses: np.ndarray):
    channels, means, scales, Ys = {}, {}, {}, {}
    owners = {n.split(".")[0] for n in layout_names}
    for leaf, bones in tree.leaf_bones().items():
        unknown = [b for b in bones if b not in owners]
        if unknown:
            raise DataError(f"leaf {leaf!r}: bone(s) {', '.join(unknown)} have no channels in the pose vector "
                            f"(bones with channels: {', '.join(sorted(owners))})")
        idx = np.array([i for i, n in enumerate(layout_names) if n.split(".")[0] in bones])
        Y = poses[:, idx]
        mu, sd = Y.mean(0), Y.std(0)
        sd = np.where(sd < 1e-4, 1.0, sd)
        channels[leaf], means[leaf], scales[leaf], Ys[leaf] = idx, mu, sd, (Y - mu) / sd
    return channels, means, scales, Ys


def _initial_latents(tree: TreeSpec, leaf_Y, activity_rows, q_of, rng, jitter):
    latents: dict[str, np.ndarray] = {}
    for name in reversed(tree.names):  # bottom-up
        if name == tree.root:
            continue
        if tree.is_leaf(name):
            Y = leaf_Y[name]
        else:
            Y = np.concatenate([latents[c] for c in tree.children(name)], axis=1)
        latents[name] = pca_embed(Y, q_of[name]) + jitter * rng.standard_normal((Y.shape[0], q_of[name]))
    Yroot = np.concatenate([latents[c] for c in tree.children(tree.root)], axis=1)
    roots = [
        pca_embed(Yroot[a:b], q_of[tree.root]) + jitter * rng.standard_normal((b - a, q_of[tree.root]))
        for a, b in activity_rows
    ]
    return latents, roots


def _log(v):
    return np.log(np.asarray(v, dtype=np.float64))


def fit(
    trials: list[Trial],
    *,
    tree: TreeSpec | None = None,
    config: FitConfig | None = None,
    progress: bool = True,
    callback=None,
) -> TrainedHGPLVM:
    """Train an H-GPLVM with one root per trial (activity) in ``trials``.

    All trials must be rendered on the same skeleton.  ``callback(iteration,
    objective)`` is called after every chunk of iterations.  Deterministic
    given ``config.seed``.
    """
    config = config or FitConfig()
    seed = config.seed
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) or not 0 <= seed <= 2**32 - 1:
        raise DataError(f"fit: seed must be an integer in [0, {2**32 - 1}], got {seed!r}")
    tree = tree or cmu_tree()
    if not trials:
        raise DataError("fit: no training trials given")
    names = trials[0].layout.channel_names
    for t in trials[1:]:
        if t.layout.channel_names != names:
            raise DataError(f"fit: trial {t.name} has a different pose layout from {trials[0].name}")
    poses = np.concatenate([t.poses for t in trials], axis=0).astype(np.float64)
    activities, start = [], 0
    for t in trials:
        if len(t) < 3:
            raise DataError(f"fit: trial {t.name} has {len(t)} frames; need at least 3")
        activities.append(Activity(t.name, np.asarray(t.frame_numbers), (start, start + len(t))))
        start += len(t)
    channels, means, scales, leaf_Y = _leaf_data(tree, names, poses)
    q_of = {n.name: n.latent_dim for n in tree.nodes}
    rng = np.random.default_rng(config.seed)
    latents, roots = _initial_latents(tree, leaf_Y, [a.rows for a in activities], q_of, rng, config.init_jitter)

    # Leaves learn all four kernel parameters; inner nodes and roots only the
    # RBF's: their bias and noise come from the config (``inner_kernel``).  Those
    # two fixed entries still sit in the optimised vector (gradient exactly 0):
    # dropping them changes L-BFGS-B's rounding (its dot products run over the
    # whole vector), and with it the trained model.
    leaf_kernel = RBFBiasParams(_log(1.0), _log(1.0), _log(0.1), _log(config.leaf_noise_init))
    inner = RBFBiasParams(_log(1.0), _log(1.0), _log(config.inner_bias), _log(config.inner_noise))
    kernels = {n: leaf_kernel if tree.is_leaf(n) else inner for n in tree.names if n != tree.root}
    root_kernels = [inner for _ in activities]

    with jax.enable_x64(True):
        history, converged, (latents, roots, kernels, root_kernels) = _optimise(
            tree, config, activities, leaf_Y, latents, roots, kernels, root_kernels, progress, callback
        )
    return TrainedHGPLVM(
        tree=tree,
        activities=activities,
        poses=poses,
        leaf_channels=channels,
        leaf_mean=means,
        leaf_scale=scales,
        latents=latents,
        root_latents=roots,
        kernels=kernels,
        root_kernels=root_kernels,
        config=config,
        objective=history,
        converged=converged,
    )


def load_training_trials(specs, *, skeleton="35", data_dir=None) -> list[Trial]:
    """One :class:`Trial` per ``TRIAL:START:STOP:STEP`` spec, on ``skeleton``."""
    from .data import load_trial, parse_trial_spec

    trials = []
    for spec in specs:
        name, frames = parse_trial_spec(spec)
        trials.append(load_trial(name, frames, skeleton=skeleton, data_dir=data_dir))
    return trials


def inner_kernel(p: RBFBiasParams, config: FitConfig, log=jnp.log) -> RBFBiasParams:
    """The kernel of an inner node or root: the learned RBF part of ``p``
    (variance, inverse width) with the fixed bias and noise of ``config``;
    whatever bias and noise ``p`` holds is ignored.  ``log`` is ``jnp.log`` in
    the objective, ``np.log``-like for the saved NumPy parameters."""
    return RBFBiasParams(p.log_variance, p.log_inverse_width, log(config.inner_bias), log(config.inner_noise))


def dynamics_covariance(n: int, config: FitConfig):
    t = jnp.linspace(0.0, 2.0 * jnp.pi, n + 1)[:-1]
    # GPmat's rbfperiodic, σ² exp(−2γ sin²((t − t')/2)), is periodic_rbf with ℓ² = 1/γ.
    K = periodic_rbf(t, t, variance=config.dynamics_variance,
                     lengthscale=1.0 / np.sqrt(config.dynamics_inverse_width))
    return K + config.dynamics_noise * jnp.eye(n)


def negative_log_posterior(params, *, tree: TreeSpec, config: FitConfig, activities, leaf_Y, dyn_chol):
    """The MAP objective: −[Σ_nodes log p(outputs | latents) + Σ_roots log p_dyn(X_root)].

    ``params`` is ``(latents, root_latents, kernels, root_kernels)``, every
    kernel an :class:`RBFBiasParams`; for inner nodes and roots only the RBF
    part counts, their bias and noise are the config's fixed values
    (:func:`inner_kernel`), so their gradient is exactly 0.
    """
    latents, roots, kernels, root_kernels = params
    total = 0.0
    for name in tree.names:
        if name == tree.root:
            continue
        if tree.is_leaf(name):
            Y, p = leaf_Y[name], kernels[name]
        else:
            Y = jnp.concatenate([latents[c] for c in tree.children(name)], axis=1)
            Y, p = Y - Y.mean(0), inner_kernel(kernels[name], config)
        total = total + log_marginal_likelihood(p, latents[name], Y)
    Yroot = jnp.concatenate([latents[c] for c in tree.children(tree.root)], axis=1)
    for a, act in enumerate(activities):
        lo, hi = act.rows
        Y = Yroot[lo:hi] - Yroot[lo:hi].mean(0)
        X = roots[a]
        total = total + log_marginal_likelihood(inner_kernel(root_kernels[a], config), X, Y)
        L = dyn_chol[a]
        alpha = jax.scipy.linalg.cho_solve((L, True), X)
        total = total - 0.5 * jnp.sum(X * alpha) - X.shape[1] * jnp.sum(jnp.log(jnp.diag(L)))
    return -total


def _optimise(tree, config, activities, leaf_Y, latents, roots, kernels, root_kernels, progress, callback):
    """L-BFGS (:func:`~hgp_ppl.optimise.minimise`) on the jitted float64 objective and gradient."""
    from jax.flatten_util import ravel_pytree

    as64 = lambda tree_: jax.tree.map(lambda v: jnp.asarray(v, jnp.float64), tree_)
    leaf_Y = as64(leaf_Y)
    dyn_chol = [jnp.linalg.cholesky(dynamics_covariance(a.rows[1] - a.rows[0], config)) for a in activities]
    flat0, unravel = ravel_pytree(as64((latents, roots, kernels, root_kernels)))

    @jax.jit
    def value_and_grad(flat):
        f = lambda v: negative_log_posterior(unravel(v), tree=tree, config=config,
                                             activities=activities, leaf_Y=leaf_Y, dyn_chol=dyn_chol)
        return jax.value_and_grad(f)(flat)

    x, history, converged = minimise(
        value_and_grad, flat0, iterations=config.iterations, tolerance=config.tolerance, gtol=1e-8, maxcor=20,
        record_initial=True, progress=progress, desc="training H-GPLVM", chunk=config.chunk,
        callback=callback, name_for_errors="training",
        hint="; try a larger inner_noise or fewer iterations",
    )
    params = unravel(jnp.asarray(x))
    to_np = lambda tree_: jax.tree.map(lambda v: np.asarray(v, np.float64), tree_)
    latents, roots, kernels, root_kernels = to_np(params)
    # Saved kernels are full RBFBiasParams, the inner ones with their fixed bias and noise.
    kernels = {n: RBFBiasParams(*k) if tree.is_leaf(n) else inner_kernel(k, config, _log)
               for n, k in kernels.items()}
    root_kernels = [inner_kernel(k, config, _log) for k in root_kernels]
    return history, converged, (latents, list(roots), kernels, root_kernels)
