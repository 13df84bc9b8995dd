"""Every sampler's result as ArviZ InferenceData, and the evaluations it spent."""

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from toy_models import ToyModel, TwoRootToy, toy_observation

from samplers import apf, diagnostics
from samplers import emcee as se

with warnings.catch_warnings():
    warnings.simplefilter("ignore", FutureWarning)
    import arviz as az


OBS = toy_observation([1.3, -0.7])


@pytest.fixture(scope="module")
def emcee_result():
    return se.make(ToyModel(), num_walkers=16, num_steps=300, init_scale=0.1).run(jax.random.PRNGKey(0), OBS)


def test_emcee_chain_walkers_as_chains_steps_as_draws(emcee_result):
    toy = ToyModel()
    idata = diagnostics.to_inference_data(emcee_result, model=toy)
    assert {"posterior", "sample_stats", "constant_data"} <= set(idata.groups())
    post = idata.posterior
    assert post["root"].dims == ("chain", "draw", "root_dim") and post["root"].shape == (16, 300, 2)
    assert post["pose"].shape == (16, 300, 2)
    np.testing.assert_allclose(post["pose"].values, post["root"].values)  # the toy decodes to its latent
    assert idata.sample_stats["lp"].shape == (16, 300)
    assert idata.sample_stats["accepted"].dtype == bool
    np.testing.assert_allclose(idata.sample_stats["accepted"].values.mean(0),
                               np.asarray(emcee_result.info.acceptance))
    assert post.attrs["logdensity_evaluations"] == 16 * 301
    np.testing.assert_array_equal(idata.constant_data["walker_activity"].values, 0)
    # the last draw of each chain is the final walker
    np.testing.assert_array_equal(post["root"].values[:, -1], np.asarray(emcee_result.particles["root"]))

    burned = idata.sel(draw=slice(100, None))
    ess = az.ess(burned, var_names=["root"])["root"].values
    rhat = az.rhat(burned, var_names=["root"])["root"].values
    assert ess.shape == (2,) and np.all(ess > 50)
    # Walkers are coupled through the stretch move, not independent chains, and
    # each holds only ~10 autocorrelation times here: R-hat is computable, near
    # 1, but noisier than for independent chains (1.17 at this seed).
    assert np.all(np.isfinite(rhat)) and np.all(rhat < 1.5)
    summary = az.summary(burned, var_names=["root"])
    mean, _ = toy.posterior_moments([1.3, -0.7])
    np.testing.assert_allclose(summary["mean"].values, mean, atol=0.15)


def test_emcee_final_walkers_as_a_particle_set(emcee_result):
    idata = diagnostics.to_inference_data(emcee_result, chain=False)
    assert idata.posterior["root"].shape == (1, 16, 2)
    np.testing.assert_allclose(idata.sample_stats["weight"].values, 1 / 16)


def test_chain_of_one_activity():
    r = se.make(TwoRootToy(), num_walkers=4, num_steps=10).run(jax.random.PRNGKey(0), OBS)
    both = diagnostics.to_inference_data(r)
    assert both.posterior["root"].shape == (8, 10, 2)
    right = diagnostics.to_inference_data(r, activity=1)
    assert right.posterior["root"].shape == (4, 10, 2)
    np.testing.assert_array_equal(right.constant_data["walker_activity"].values, 1)
    with pytest.raises(ValueError, match="no walkers"):
        diagnostics.to_inference_data(r, activity=2)


def test_weighted_particle_sets_resampled_or_weighted():
    toy = ToyModel()
    r = apf.make(toy, num_particles=50, num_layers=3).run(jax.random.PRNGKey(0), OBS)
    eq = diagnostics.to_inference_data(r, model=toy)
    assert set(eq.groups()) == {"posterior", "sample_stats"}
    assert eq.posterior["root"].shape == (1, 50, 2) and eq.posterior["pose"].shape == (1, 50, 2)
    assert eq.posterior["activity"].shape == (1, 50)
    np.testing.assert_allclose(eq.sample_stats["weight"].values, 1 / 50)
    # resampled draws are copies of particles, in proportion to their weights
    src = eq.sample_stats["particle"].values[0]
    np.testing.assert_array_equal(eq.posterior["root"].values[0], np.asarray(r.particles["root"])[src])
    w = np.asarray(r.weights)
    np.testing.assert_allclose(np.bincount(src, minlength=50) / 50, w, atol=1 / 50 + 1e-6)
    kept = diagnostics.to_inference_data(r, resample=False)
    np.testing.assert_allclose(kept.sample_stats["weight"].values[0], w / w.sum(), rtol=1e-5)
    np.testing.assert_array_equal(kept.posterior["root"].values[0], np.asarray(r.particles["root"]))
    assert diagnostics.evaluations(r) == 50 * 3 == kept.posterior.attrs["logdensity_evaluations"]
    az.ess(eq, var_names=["root"])  # runs on one chain
    with pytest.raises(ValueError, match="keeps no chain"):
        diagnostics.to_inference_data(r, chain=True)


def test_smc_result():
    pytest.importorskip("blackjax")
    from samplers import smc

    r = smc.make(ToyModel(), num_particles=100, num_mcmc_steps=2).run(jax.random.PRNGKey(0), OBS)
    idata = diagnostics.to_inference_data(r, rng_key=jax.random.PRNGKey(1))
    assert idata.posterior["root"].shape == (1, 100, 2)
    assert diagnostics.evaluations(r) == int(r.logdensity_evaluations) > 0


def test_run_frames_results_need_a_frame():
    toy = ToyModel()
    s = apf.make(toy, num_particles=20, num_layers=2)
    obs = jax.tree.map(lambda *x: jnp.stack(x), OBS, toy_observation([0.0, 0.0]))
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    runs = [s.run(keys[i], jax.tree.map(lambda x, i=i: x[i], obs)) for i in range(2)]
    r = jax.tree.map(lambda *x: jnp.stack(x), *runs)  # what run_frames returns
    assert diagnostics.evaluations(r) == 2 * 20 * 2
    with pytest.raises(ValueError, match="frame=i"):
        diagnostics.to_inference_data(r)
    one = diagnostics.to_inference_data(r, frame=1)
    assert one.posterior["root"].shape == (1, 20, 2)
