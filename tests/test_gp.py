"""Kernels and the GP node against closed forms (NumPy, SciPy)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import multivariate_normal

from hgp_ppl import gp, kernels


@pytest.fixture
def small():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(7, 2))
    Y = rng.normal(size=(7, 3))
    params = kernels.RBFBiasParams(*np.log([1.3, 0.7, 0.2, 0.05]))
    return X, Y, params


def numpy_kernel(A, B, var, gamma, b):
    d2 = ((A[:, None, :] - B[None, :, :]) ** 2).sum(-1)
    return var * np.exp(-0.5 * gamma * d2) + b


def test_log_marginal_likelihood_matches_scipy(small):
    X, Y, p = small
    with jax.enable_x64(True):
        got = float(gp.log_marginal_likelihood(p, jnp.asarray(X), jnp.asarray(Y)))
    K = numpy_kernel(X, X, 1.3, 0.7, 0.2) + (0.05 + gp.JITTER) * np.eye(7)
    ref = sum(multivariate_normal(np.zeros(7), K).logpdf(Y[:, d]) for d in range(3))
    assert got == pytest.approx(ref, rel=1e-7)


def test_predictive_mean_and_variance_match_closed_form(small):
    X, Y, p = small
    mean, scale = np.array([1.0, -2.0, 0.5]), np.array([2.0, 1.0, 3.0])
    x = np.array([0.3, -0.4])
    with jax.enable_x64(True):
        post = gp.posterior(p, jnp.asarray(X), jnp.asarray(Y), mean, scale)
        mu, var = gp.predict(post, jnp.asarray(x))
        mu_nf, var_nf = gp.predict(post, jnp.asarray(x), include_noise=False)
    np.testing.assert_array_equal(mu_nf, mu)  # the noise changes the variance only
    K = numpy_kernel(X, X, 1.3, 0.7, 0.2) + (0.05 + gp.JITTER) * np.eye(7)
    k = numpy_kernel(x[None], X, 1.3, 0.7, 0.2)[0]
    ref_mu = mean + scale * (k @ np.linalg.solve(K, Y))
    ref_var = 1.3 + 0.2 - k @ np.linalg.solve(K, k)
    np.testing.assert_allclose(mu, ref_mu, rtol=1e-9)
    np.testing.assert_allclose(var_nf, ref_var * scale**2, rtol=1e-8)
    np.testing.assert_allclose(var, (ref_var + 0.05) * scale**2, rtol=1e-8)


def test_predicting_at_a_training_point_returns_nearly_its_output():
    rng = np.random.default_rng(1)
    X = rng.normal(size=(10, 2))
    Y = np.sin(X[:, :1] * 2)
    p = kernels.RBFBiasParams(*np.log([1.0, 1.0, 0.01, 1e-6]))
    with jax.enable_x64(True):
        post = gp.posterior(p, jnp.asarray(X), jnp.asarray(Y))
        mu, var = gp.predict(post, jnp.asarray(X[3]), include_noise=False)
    assert abs(float(mu[0]) - Y[3, 0]) < 1e-4
    assert float(var[0]) < 1e-4


def test_duplicate_points_give_no_nan():
    X = jnp.asarray(np.repeat(np.array([[0.1, 0.2], [1.0, -1.0]]), 5, axis=0), jnp.float32)
    Y = jnp.asarray(np.random.default_rng(2).normal(size=(10, 2)), jnp.float32)
    p = kernels.RBFBiasParams(*jnp.log(jnp.array([1.0, 1.0, 0.1, 1e-8])))
    lml = gp.log_marginal_likelihood(p, X, Y)
    grads = jax.grad(lambda pp, xx: gp.log_marginal_likelihood(pp, xx, Y), argnums=(0, 1))(p, X)
    assert np.isfinite(float(lml))
    assert all(np.all(np.isfinite(np.asarray(g))) for g in jax.tree.leaves(grads))
    mu, var = gp.predict(gp.posterior(p, X, Y), X[0])
    assert np.all(np.isfinite(np.asarray(mu))) and np.all(np.asarray(var) > 0)


def test_periodic_kernel_is_periodic_and_closed_form():
    t = jnp.linspace(0, 2 * np.pi, 9)
    K = np.asarray(kernels.periodic_rbf(t, t, variance=2.0, lengthscale=0.7))
    np.testing.assert_allclose(K[0, -1], 2.0, rtol=1e-6)  # t = 0 and t = 2π coincide
    d = float(t[3] - t[1])
    np.testing.assert_allclose(K[1, 3], 2.0 * np.exp(-2 * np.sin(d / 2) ** 2 / 0.7**2), rtol=1e-6)
    assert np.all(np.linalg.eigvalsh(K + 1e-6 * np.eye(9)) > 0)


def test_training_objective_gradient_matches_finite_differences(train_trials):
    """The MAP objective's gradient (w.r.t. latents and kernel parameters)
    against central differences in float64, on a shortened version of the data."""
    from jax.flatten_util import ravel_pytree

    from hgp_ppl import training
    from hgp_ppl.hierarchy import cmu_tree

    short = [t for t in train_trials]
    cfg = training.FitConfig(iterations=0)
    tree = cmu_tree()
    names = short[0].layout.channel_names
    poses = np.concatenate([t.poses[:8] for t in short])
    _, _, _, leaf_Y = training._leaf_data(tree, names, poses)
    acts = [training.Activity("a", np.arange(8), (0, 8)), training.Activity("b", np.arange(8), (8, 16))]
    q = {n.name: 2 for n in tree.nodes}
    lat, roots = training._initial_latents(tree, leaf_Y, [a.rows for a in acts], q, np.random.default_rng(0), 0.1)
    kern = {n: kernels.RBFBiasParams(*np.log([1.2, 0.8, 0.1, 0.05])) for n in tree.names if n != "root"}
    rk = [kernels.RBFBiasParams(*np.log([1.1, 0.9, 1e-6, 1e-3]))] * 2
    with jax.enable_x64(True):
        dyn = [jnp.linalg.cholesky(training.dynamics_covariance(8, cfg)) for _ in acts]
        flat, unravel = ravel_pytree(jax.tree.map(jnp.asarray, (lat, roots, kern, rk)))
        f = jax.jit(lambda v: training.negative_log_posterior(
            unravel(v), tree=tree, config=cfg, activities=acts,
            leaf_Y=jax.tree.map(jnp.asarray, leaf_Y), dyn_chol=dyn))
        g = np.asarray(jax.grad(f)(flat))
        rng = np.random.default_rng(3)
        idx = rng.choice(flat.size, 25, replace=False)
        h = 1e-5
        for i in idx:
            e = np.zeros(flat.size)
            e[i] = h
            fd = (float(f(flat + e)) - float(f(flat - e))) / (2 * h)
            assert g[i] == pytest.approx(fd, rel=1e-4, abs=1e-4), f"parameter {i}"
