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
  white ``dynamics_noise``), or, for a one-off motion (``dynamics="rbf"``),
  the same RBF without the wrap-around over ``t = 2π i / (N − 1)``;
- optionally sparse nodes (``FitConfig.inducing``; :mod:`hgp_ppl.sparse`):
  inducing inputs initialised on evenly spaced rows of the PCA latents and
  optimised with everything else;
- PCA initialisation: every latent space is the first ``q`` principal
  components of its outputs, scaled to unit variance (GPmat's ``ppcaEmbed``);
- then all latents and kernel parameters are optimised jointly with L-BFGS
  (:func:`hgp_ppl.optimise.minimise`: SciPy's L-BFGS-B algorithm, compiled
  whole by JAX) in float64.

The objective's gradient is written out per GP node
(:func:`gp_log_marginal_likelihood`) rather than differentiated through the
Cholesky factorisation: the same numbers up to rounding, fewer triangular
solves, which is where training spends its time.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from .data import Trial, parse_training_spec
from .errors import DataError
from .gp import LOG_2PI, gram
from .hierarchy import TreeSpec, cmu_tree
from .kernels import RBFBiasParams, periodic_rbf
from .optimise import minimise
from .sparse import APPROXIMATIONS, initial_inducing, sparse_log_likelihood
from .state import DYNAMICS, Activity, FitConfig, TrainedHGPLVM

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
    dynamics=None,
    progress: bool = True,
    callback=None,
) -> TrainedHGPLVM:
    """Train an H-GPLVM with one root per trial (activity) in ``trials``.

    ``dynamics``: each root's dynamics prior, one of :data:`~hgp_ppl.state.DYNAMICS`
    per trial (default ``"periodic"`` for all: every activity a cycle).

    ``progress``: False, True (a stage labelled ``train H-GPLVM (A activities)``)
    or the stage's label (:mod:`hgp_ppl.progress`).
    All trials must be rendered on the same skeleton.  ``callback(iteration,
    objective)`` is called every ``config.chunk`` iterations, and after the
    last one.  Deterministic given ``config.seed`` (on one machine and library
    version).  The result's ``stats`` say how long compiling and fitting took.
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
    dynamics = ["periodic"] * len(trials) if dynamics is None else list(dynamics)
    if len(dynamics) != len(trials):
        raise DataError(f"fit: {len(dynamics)} dynamics priors for {len(trials)} trials; expected one each")
    for t, kind in zip(trials, dynamics):
        if kind not in DYNAMICS:
            raise DataError(f"fit: trial {t.name}: unknown dynamics prior {kind!r}; expected one of "
                            f"{', '.join(DYNAMICS)}")
    _check_sparse_config(config, tree)
    poses = np.concatenate([t.poses for t in trials], axis=0).astype(np.float64)
    activities, start = [], 0
    for t, kind in zip(trials, dynamics):
        if len(t) < 3:
            raise DataError(f"fit: trial {t.name} has {len(t)} frames; need at least 3")
        activities.append(Activity(t.name, np.asarray(t.frame_numbers), (start, start + len(t)), kind))
        start += len(t)
    channels, means, scales, leaf_Y = _leaf_data(tree, names, poses)
    q_of = {n.name: n.latent_dim for n in tree.nodes}
    rng = np.random.default_rng(config.seed)
    latents, roots = _initial_latents(tree, leaf_Y, [a.rows for a in activities], q_of, rng, config.init_jitter)
    inducing = {n: initial_inducing(latents[n], m) for n in tree.names
                if n != tree.root and (m := config.inducing_for(n, poses.shape[0]))}
    # A root is sparse when its activity has more frames than the root's inducing count.
    root_inducing = {str(a): initial_inducing(x, m) for a, x in enumerate(roots)
                     if (m := config.inducing_for(tree.root, len(x)))}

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
        result, (latents, roots, kernels, root_kernels, inducing, root_inducing) = _optimise(
            tree, config, activities, leaf_Y, (latents, roots, kernels, root_kernels, inducing, root_inducing),
            progress, callback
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
        inducing=inducing,
        root_inducing={int(a): z for a, z in root_inducing.items()},
        objective=result.history,
        converged=result.stats.converged,
        stats=result.stats,
    )


def _check_sparse_config(config: FitConfig, tree: TreeSpec) -> None:
    if config.approximation not in APPROXIMATIONS:
        raise DataError(f"fit: unknown sparse approximation {config.approximation!r}; expected one of "
                        f"{', '.join(APPROXIMATIONS)}")
    if isinstance(config.inducing, bool) or not isinstance(config.inducing, (int, np.integer)) or config.inducing < 0:
        raise DataError(f"fit: inducing must be a whole number >= 0 (0: full GPs), got {config.inducing!r}")
    for item in config.inducing_per_node:
        if not (isinstance(item, tuple) and len(item) == 2):
            raise DataError(f"fit: inducing_per_node holds {item!r}; expected (node, M) pairs")
        node, m = item
        if node not in tree.names:
            raise DataError(f"fit: inducing_per_node names {node!r}, which is not a node of the tree "
                            f"(nodes: {', '.join(tree.names)})")
        if isinstance(m, bool) or not isinstance(m, (int, np.integer)) or m < 0:
            raise DataError(f"fit: inducing_per_node gives {node!r} {m!r} inducing inputs; expected a whole "
                            "number >= 0 (0: a full GP)")


def load_training_trials(specs, *, skeleton="35", data_dir=None) -> list[Trial]:
    """One :class:`Trial` per ``TRIAL:START:STOP:STEP`` spec, on ``skeleton``; a
    ``:periodic``/``:rbf`` suffix (:func:`parse_training_spec`) is allowed and ignored."""
    from .data import load_trial, parse_trial_spec

    trials = []
    for spec in specs:
        name, frames = parse_trial_spec(parse_training_spec(spec)[0])
        trials.append(load_trial(name, frames, skeleton=skeleton, data_dir=data_dir))
    return trials


@jax.custom_vjp
def gaussian_columns_log_density(K, Y):
    """Σ_d log N(Y[:, d] | 0, K) without its constant −(N D / 2) log 2π.

    Computed as :func:`hgp_ppl.gp.log_marginal_likelihood` does (Cholesky
    factor, ``cho_solve``), with the gradient written out."""
    return _log_density_forward(K, Y)[0]


def _log_density_forward(K, Y):
    L = jnp.linalg.cholesky(K)
    alpha = jax.scipy.linalg.cho_solve((L, True), Y)
    return -0.5 * jnp.sum(Y * alpha) - Y.shape[1] * jnp.sum(jnp.log(jnp.diag(L))), (L, alpha)


def _log_density_backward(residuals, ct):
    # d/dK = (α αᵀ − D K⁻¹) / 2 and d/dY = −α, with K⁻¹ = L⁻ᵀ L⁻¹: one triangular
    # solve and one product, where differentiating through the factorisation
    # takes several solves with N right-hand sides, the bulk of training's time.
    L, alpha = residuals
    W = jax.scipy.linalg.solve_triangular(L, jnp.eye(L.shape[0], dtype=L.dtype), lower=True)
    G = 0.5 * (alpha @ alpha.T - alpha.shape[1] * (W.T @ W))
    return ct * 0.5 * (G + G.T), -ct * alpha


gaussian_columns_log_density.defvjp(_log_density_forward, _log_density_backward)


def gp_log_marginal_likelihood(params: RBFBiasParams, X, Y):
    """log p(Y | X) of one GP node, :func:`hgp_ppl.gp.log_marginal_likelihood`
    with the gradient of :func:`gaussian_columns_log_density`."""
    n, d = Y.shape
    return gaussian_columns_log_density(gram(params, X), Y) - 0.5 * n * d * LOG_2PI


def inner_kernel(p: RBFBiasParams, config: FitConfig, log=jnp.log) -> RBFBiasParams:
    """The kernel of an inner node or root: the learned RBF part of ``p``
    (variance, inverse width) with the fixed bias and noise of ``config``;
    whatever bias and noise ``p`` holds is ignored.  ``log`` is ``jnp.log`` in
    the objective, ``np.log``-like for the saved NumPy parameters."""
    return RBFBiasParams(p.log_variance, p.log_inverse_width, log(config.inner_bias), log(config.inner_noise))


def dynamics_covariance(n: int, config: FitConfig, kind: str = "periodic"):
    """The roots' dynamics prior covariance (n, n) over an activity's n frames
    (each root latent dimension), plus ``config.dynamics_noise`` · I.

    ``"periodic"``: a periodic RBF over times spread evenly over one period
    (GPmat's ``rbfperiodic``), so the last frame leads back to the first.
    ``"rbf"``: an RBF ``σ² exp(−γ/2 (t − t')²)`` over ``t`` from 0 to 2π, first
    and last frame included, for a motion that does not repeat; near the
    diagonal it is the periodic kernel (sin x ≈ x), so the two priors are
    equally smooth from frame to frame."""
    if kind == "rbf":
        t = jnp.linspace(0.0, 2.0 * jnp.pi, n)
        d = t[:, None] - t[None, :]
        K = config.dynamics_variance * jnp.exp(-0.5 * config.dynamics_inverse_width * d**2)
        return K + config.dynamics_noise * jnp.eye(n)
    t = jnp.linspace(0.0, 2.0 * jnp.pi, n + 1)[:-1]
    # GPmat's rbfperiodic, σ² exp(−2γ sin²((t − t')/2)), is periodic_rbf with ℓ² = 1/γ.
    K = periodic_rbf(t, t, variance=config.dynamics_variance,
                     lengthscale=1.0 / np.sqrt(config.dynamics_inverse_width))
    return K + config.dynamics_noise * jnp.eye(n)


def negative_log_posterior(params, *, tree: TreeSpec, config: FitConfig, activities, leaf_Y, dyn_chol):
    """The MAP objective: −[Σ_nodes log p(outputs | latents) + Σ_roots log p_dyn(X_root)].

    ``params`` is ``(latents, root_latents, kernels, root_kernels, inducing,
    root_inducing)``, every kernel an :class:`RBFBiasParams`; for inner nodes
    and roots only the RBF part counts, their bias and noise are the config's
    fixed values (:func:`inner_kernel`), so their gradient is exactly 0.  A node
    in ``inducing`` (node -> Z (M, q)), or a root in ``root_inducing`` (``str(a)``
    -> Z), is sparse (:mod:`hgp_ppl.sparse`, ``config.approximation``); the two
    may be left out (full GPs).
    """
    latents, roots, kernels, root_kernels, *rest = params
    inducing, root_inducing = (list(rest) + [{}, {}])[:2]
    total = 0.0
    for name in tree.names:
        if name == tree.root:
            continue
        if tree.is_leaf(name):
            Y, p = leaf_Y[name], kernels[name]
        else:
            Y = jnp.concatenate([latents[c] for c in tree.children(name)], axis=1)
            Y, p = Y - Y.mean(0), inner_kernel(kernels[name], config)
        if name in inducing:
            total = total + sparse_log_likelihood(p, inducing[name], latents[name], Y, config.approximation)
        else:
            total = total + gp_log_marginal_likelihood(p, latents[name], Y)
    Yroot = jnp.concatenate([latents[c] for c in tree.children(tree.root)], axis=1)
    for a, act in enumerate(activities):
        lo, hi = act.rows
        Y = Yroot[lo:hi] - Yroot[lo:hi].mean(0)
        X, p = roots[a], inner_kernel(root_kernels[a], config)
        if str(a) in root_inducing:
            total = total + sparse_log_likelihood(p, root_inducing[str(a)], X, Y, config.approximation)
        else:
            total = total + gp_log_marginal_likelihood(p, X, Y)
        L = dyn_chol[a]
        alpha = jax.scipy.linalg.cho_solve((L, True), X)
        total = total - 0.5 * jnp.sum(X * alpha) - X.shape[1] * jnp.sum(jnp.log(jnp.diag(L)))
    return -total


def _flatten(params):
    """``params`` (a PyTree of arrays) as one float64 vector, and the inverse.

    The layout of :func:`jax.flatten_util.ravel_pytree`, built in NumPy: the
    inverse slices a traced vector inside the objective, and a NumPy one after
    training without compiling a slice per parameter block."""
    leaves, treedef = jax.tree.flatten(params)
    leaves = [np.asarray(v, dtype=np.float64) for v in leaves]
    ends = np.cumsum([v.size for v in leaves])
    flat = np.concatenate([v.ravel() for v in leaves])

    def unravel(vector):
        return treedef.unflatten([vector[end - v.size : end].reshape(v.shape) for v, end in zip(leaves, ends)])

    return flat, unravel


@functools.partial(jax.jit, static_argnums=(0, 1, 2, 3, 4))  # one compilation, not one per operation
def _dynamics_cholesky(sizes: tuple[int, ...], variance: float, inverse_width: float, noise: float,
                       kinds: tuple[str, ...]):
    """Cholesky factors of the roots' dynamics prior covariances, one per activity (size and kind)."""
    config = FitConfig(dynamics_variance=variance, dynamics_inverse_width=inverse_width, dynamics_noise=noise)
    return [jnp.linalg.cholesky(dynamics_covariance(n, config, k)) for n, k in zip(sizes, kinds)]


def _optimise(tree, config, activities, leaf_Y, params, progress, callback):
    """L-BFGS (:func:`~hgp_ppl.optimise.minimise`, compiled whole) on the float64 objective."""
    from .progress import stage_label

    enabled, label = stage_label(progress, f"train H-GPLVM ({len(activities)} activities)")
    leaf_Y = {k: np.asarray(v, dtype=np.float64) for k, v in leaf_Y.items()}
    kinds = tuple(a.dynamics for a in activities)
    dyn_chol = _dynamics_cholesky(tuple(a.rows[1] - a.rows[0] for a in activities), config.dynamics_variance,
                                  config.dynamics_inverse_width, config.dynamics_noise, kinds)
    # With no sparse node, ``inducing`` is an empty dict: no entries in the
    # vector, which stays what it was before sparse nodes existed.
    flat0, unravel = _flatten(params)

    # The data travel as arguments of the compiled loop, not as constants folded into it.
    def value_and_grad(flat, leaf_Y, dyn_chol):
        f = lambda v: negative_log_posterior(unravel(v), tree=tree, config=config,
                                             activities=activities, leaf_Y=leaf_Y, dyn_chol=dyn_chol)
        return jax.value_and_grad(f)(flat)

    result = minimise(
        value_and_grad, flat0, args=(leaf_Y, dyn_chol), iterations=config.iterations,
        tolerance=config.tolerance, gtol=1e-8, memory=20, record_initial=True, progress=enabled,
        desc=label, chunk=config.chunk, callback=callback, name_for_errors="training",
        hint="; try a larger inner_noise or fewer iterations",
        # Fits of the same tree, activity sizes and objective settings (training
        # seeds, say) share one compilation; seed, iteration count and initial
        # values do not enter the compiled objective.
        cache_key=("H-GPLVM", tree, tuple((a.rows, a.dynamics) for a in activities),
                   dataclasses.replace(config, seed=0, iterations=0, init_jitter=0.0, leaf_noise_init=0.0)),
    )
    latents, roots, kernels, root_kernels, inducing, root_inducing = jax.tree.map(np.array, unravel(result.x))
    # Saved kernels are full RBFBiasParams, the inner ones with their fixed bias and noise.
    kernels = {n: RBFBiasParams(*k) if tree.is_leaf(n) else inner_kernel(k, config, _log)
               for n, k in kernels.items()}
    root_kernels = [inner_kernel(k, config, _log) for k in root_kernels]
    return result, (latents, list(roots), kernels, root_kernels, inducing, root_inducing)
