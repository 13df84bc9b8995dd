"""Backed-off targets: which nodes are cut and kept, the density they define
(normalised kernel densities, the model's likelihood, ancestral draws that
match the prior), and that they let body parts from different frames combine."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hgp_ppl.backed_off import BackedOff, kernel_density_logpdf, tree_structure
from hgp_ppl.observation import observe
from samplers import base


def test_the_cut_releases_one_level_and_drops_what_reaches_no_leaf(model):
    kept, released = tree_structure(model, 1)
    assert set(released) == {"lower_body", "abdomen", "upper_body"}
    assert "root" not in kept and set(kept) == set(model.nodes) - {"root"}
    kept, released = tree_structure(model, 2)
    assert set(released) == {"left_leg", "right_leg", "left_arm", "head", "right_arm"}
    # The abdomen is a leaf above the cut: it and the root stay; the two
    # inner nodes above the cut reach no leaf any more and are marginalised out.
    assert set(kept) == {"root", "abdomen", *released}
    assert model.backed_off(0) is model
    assert model.backed_off(1).num_components == 1
    assert model.backed_off(2).num_components == model.num_components  # the root's mixture stays


@pytest.mark.parametrize("depth", [-1, 3, 1.5, True])
def test_a_bad_depth_says_what_was_expected(model, depth):
    with pytest.raises(ValueError, match="integer from 0"):
        model.backed_off(depth)


def test_the_kernel_density_is_normalised():
    """∫ KDE = 1 on a grid that covers it (closed form: a mixture of Gaussians)."""
    pts = jnp.asarray([[0.0, 0.0], [1.0, -0.5], [-0.7, 0.4]])
    g = np.linspace(-4, 4, 241)
    xx, yy = np.meshgrid(g, g)
    grid = jnp.asarray(np.stack([xx.ravel(), yy.ravel()], 1))
    dens = np.exp(np.asarray(jax.vmap(lambda x: kernel_density_logpdf(x, pts, 0.5))(grid)))
    assert abs(dens.sum() * (g[1] - g[0]) ** 2 - 1.0) < 1e-3
    # One centre: exactly the Gaussian's log-density.
    x = jnp.asarray([0.3, -0.2])
    expected = -0.5 * float(jnp.sum(x**2)) / 0.25 - np.log(2 * np.pi * 0.25)
    assert float(kernel_density_logpdf(x, pts[:1], 0.5)) == pytest.approx(expected, abs=1e-5)


def test_draws_follow_the_released_nodes_kernel_density(model):
    """A released node's draws have the KDE's moments: the centres' mean and
    their variance plus h² (4000 draws: the mean within 4 standard errors)."""
    b = model.backed_off(1)
    draws = jax.jit(jax.vmap(b.sample_prior))(jax.random.split(jax.random.PRNGKey(0), 4000))
    for node in b.released:
        X = np.asarray(b.training_latents(node))
        x = np.asarray(draws[node])
        var = X.var(0) + float(b.bandwidth) ** 2
        assert np.all(np.abs(x.mean(0) - X.mean(0)) < 4 * np.sqrt(var / len(x)))
        np.testing.assert_allclose(x.var(0), var, rtol=0.1)


def test_the_log_prior_is_the_sum_of_its_factors(model):
    """Depth 1: Σ released KDEs + Σ conditionals below, written out here."""
    b = model.backed_off(1)
    x = b.sample_prior(jax.random.PRNGKey(3))
    total = sum(float(kernel_density_logpdf(x[n], b.training_latents(n), b.bandwidth)) for n in b.released)
    for n in b.kept_nodes:
        if n in b.released:
            continue
        mean, var = model.conditional(n, x[model.parent(n)], 0)
        total += float(jnp.sum(-0.5 * (x[n] - mean) ** 2 / var - 0.5 * jnp.log(2 * np.pi * var)))
    assert float(b.log_prior(x)) == pytest.approx(total, rel=1e-4, abs=1e-3)
    g = jax.grad(b.log_prior)(x)
    assert all(np.all(np.isfinite(np.asarray(v))) for v in jax.tree.leaves(g))


def test_the_likelihood_is_the_models(model, walk35):
    truth = model.markers(jnp.asarray(walk35.poses[10]))
    obs = observe(truth)
    full, _ = model.training_position(5)
    b = model.backed_off(2)
    kept = {n: full[n] for n in b.kept_nodes}
    assert float(b.log_likelihood(kept, obs)) == pytest.approx(float(model.log_likelihood(full, obs)), rel=1e-6)
    np.testing.assert_allclose(np.asarray(b.decode(kept)), np.asarray(model.decode(full)), rtol=1e-6)


def test_backing_off_lets_parts_of_different_frames_combine(model):
    """Legs of one training frame with arms of another, far apart in the cycle:
    the model's own prior finds the pair much less likely than a real training
    frame, the leaves-released target about as likely (each part is a training
    latent)."""
    (x0, a0), (x1, _) = model.training_position(0), model.training_position(20)
    mixed = dict(x0)
    for n in ("left_arm", "head", "right_arm", "upper_body"):
        mixed[n] = x1[n]
    drop_model = float(model.component(a0).log_prior(mixed)) - float(model.component(a0).log_prior(x0))
    b = model.backed_off(2)
    keep = lambda p: {n: p[n] for n in b.kept_nodes}
    drop_backed = float(b.log_prior(keep(mixed))) - float(b.log_prior(keep(x0)))
    assert drop_model < -20  # the hierarchy ties the arms to the legs
    assert abs(drop_backed) < 5  # each part's density at a training latent


def test_a_backed_off_target_is_a_jit_argument_and_a_plain_target(model):
    b = model.backed_off(2)
    assert isinstance(b, BackedOff) and isinstance(b, base.Target)
    assert not isinstance(b, base.Hierarchy)  # samplers treat it as a flat target
    x = b.sample_prior(jax.random.PRNGKey(1))
    lp = jax.jit(lambda t, p: t.log_prior(p))
    assert float(lp(b, x)) == pytest.approx(float(b.log_prior(x)), rel=1e-5)
    # A component (the activity) is a plain target with the component's prior.
    c = base.component(b, 1)
    assert float(c.log_prior(x)) == pytest.approx(float(b.log_prior_given(x, 1)), rel=1e-6)
