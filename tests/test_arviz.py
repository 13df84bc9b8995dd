"""Every sampler's result as ArviZ InferenceData, and the evaluations it spent."""

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from toy_models import ToyModel, TwoRootToy, toy_observation

from hgp_ppl.observation import Orthographic2D, observe
from samplers import apf, diagnostics
from samplers import emcee as se

with warnings.catch_warnings():
    warnings.simplefilter("ignore", FutureWarning)
    import arviz as az


OBS = toy_observation([1.3, -0.7])


@pytest.fixture(scope="module")
def emcee_result():
    return se.make(ToyModel(), num_walkers=16, num_steps=300).run(jax.random.PRNGKey(0), OBS)


def test_emcee_chain_walkers_as_chains_steps_as_draws(emcee_result):
    toy = ToyModel()
    idata = diagnostics.to_inference_data(emcee_result, model=toy)
    assert {"posterior", "sample_stats", "constant_data"} <= set(idata.groups())
    post = idata.posterior
    # a toy's position is a bare array: one variable, "position"
    assert set(post.data_vars) == {"position", "pose"}
    assert post["position"].dims == ("chain", "draw", "position_dim") and post["position"].shape == (16, 300, 2)
    assert post["pose"].shape == (16, 300, 2)
    np.testing.assert_allclose(post["pose"].values, post["position"].values)  # the toy decodes to its point
    # walker w's draws are its chain: info.chain (steps, walkers, 2) transposed
    np.testing.assert_array_equal(post["position"].values, np.swapaxes(np.asarray(emcee_result.info.chain), 0, 1))
    assert idata.sample_stats["lp"].shape == (16, 300)
    assert idata.sample_stats["accepted"].dtype == bool
    np.testing.assert_allclose(idata.sample_stats["accepted"].values.mean(0),
                               np.asarray(emcee_result.info.acceptance))
    assert post.attrs["logdensity_evaluations"] == 16 * 301
    np.testing.assert_array_equal(idata.constant_data["walker_activity"].values, 0)
    # the last draw of each chain is the final walker
    np.testing.assert_array_equal(post["position"].values[:, -1], np.asarray(emcee_result.particles))

    burned = idata.sel(draw=slice(100, None))
    ess = az.ess(burned, var_names=["position"])["position"].values
    rhat = az.rhat(burned, var_names=["position"])["position"].values
    assert ess.shape == (2,) and np.all(ess > 50)
    # Walkers are coupled through the stretch move, not independent chains, and
    # each holds only ~10 autocorrelation times here: R-hat is computable, near
    # 1, but noisier than for independent chains (1.17 at this seed).
    assert np.all(np.isfinite(rhat)) and np.all(rhat < 1.5)
    summary = az.summary(burned, var_names=["position"])
    mean, _ = toy.posterior_moments([1.3, -0.7])
    np.testing.assert_allclose(summary["mean"].values, mean, atol=0.15)


def test_emcee_final_walkers_as_a_particle_set(emcee_result):
    idata = diagnostics.to_inference_data(emcee_result, chain=False)
    assert idata.posterior["position"].shape == (1, 16, 2)
    np.testing.assert_allclose(idata.sample_stats["weight"].values, 1 / 16)
    np.testing.assert_array_equal(idata.posterior["activity"].values, 0)


def test_chain_of_one_activity():
    """The activity filter keeps the walkers whose component (``Result.components``)
    is that activity; each is decoded by its own component of the model."""
    toy = TwoRootToy()
    r = se.make(toy, num_walkers=4, num_steps=10).run(jax.random.PRNGKey(0), OBS)
    comps = np.asarray(r.components)
    assert comps.tolist() == [0] * 4 + [1] * 4
    both = diagnostics.to_inference_data(r, model=toy)
    assert both.posterior["position"].shape == (8, 10, 2)
    np.testing.assert_array_equal(both.constant_data["walker_activity"].values, comps)
    np.testing.assert_allclose(both.posterior["pose"].values, both.posterior["position"].values)
    right = diagnostics.to_inference_data(r, activity=1)
    assert right.posterior["position"].shape == (4, 10, 2)
    np.testing.assert_array_equal(right.constant_data["walker_activity"].values, 1)
    chain = np.swapaxes(np.asarray(r.info.chain), 0, 1)  # (W, S, 2)
    np.testing.assert_array_equal(right.posterior["position"].values, chain[comps == 1])
    np.testing.assert_array_equal(right.sample_stats["lp"].values, np.asarray(r.info.log_prob).T[comps == 1])
    left = diagnostics.to_inference_data(r, activity=0)
    np.testing.assert_array_equal(left.posterior["position"].values, chain[comps == 0])
    with pytest.raises(ValueError, match="no walkers"):
        diagnostics.to_inference_data(r, activity=2)


def test_weighted_particle_sets_resampled_or_weighted():
    toy = ToyModel()
    r = apf.make(toy, num_particles=50, num_layers=3).run(jax.random.PRNGKey(0), OBS)
    eq = diagnostics.to_inference_data(r, model=toy)
    assert set(eq.groups()) == {"posterior", "sample_stats"}
    assert eq.posterior["position"].shape == (1, 50, 2) and eq.posterior["pose"].shape == (1, 50, 2)
    assert eq.posterior["activity"].shape == (1, 50)
    np.testing.assert_array_equal(eq.posterior["activity"].values, 0)
    np.testing.assert_allclose(eq.sample_stats["weight"].values, 1 / 50)
    # resampled draws are copies of particles, in proportion to their weights
    src = eq.sample_stats["particle"].values[0]
    np.testing.assert_array_equal(eq.posterior["position"].values[0], np.asarray(r.particles)[src])
    w = np.asarray(r.weights)
    np.testing.assert_allclose(np.bincount(src, minlength=50) / 50, w, atol=1 / 50 + 1e-6)
    kept = diagnostics.to_inference_data(r, resample=False)
    np.testing.assert_allclose(kept.sample_stats["weight"].values[0], w / w.sum(), rtol=1e-5)
    np.testing.assert_array_equal(kept.posterior["position"].values[0], np.asarray(r.particles))
    assert diagnostics.evaluations(r) == 50 * 3 == kept.posterior.attrs["logdensity_evaluations"]
    az.ess(eq, var_names=["position"])  # runs on one chain
    with pytest.raises(ValueError, match="keeps no chain"):
        diagnostics.to_inference_data(r, chain=True)


def test_particle_set_activity_is_each_draws_component():
    toy = TwoRootToy()
    r = apf.make(toy, num_particles=50, num_layers=3).run(jax.random.PRNGKey(0), OBS)
    comps = np.asarray(r.components)
    assert set(np.unique(comps)) <= {0, 1}
    eq = diagnostics.to_inference_data(r, model=toy)
    src = eq.sample_stats["particle"].values[0]
    np.testing.assert_array_equal(eq.posterior["activity"].values[0], comps[src])
    kept = diagnostics.to_inference_data(r, resample=False)
    np.testing.assert_array_equal(kept.posterior["activity"].values[0], comps)


def test_smc_result():
    pytest.importorskip("blackjax")
    from samplers import smc

    r = smc.make(ToyModel(), num_particles=100, num_mcmc_steps=2).run(jax.random.PRNGKey(0), OBS)
    idata = diagnostics.to_inference_data(r, rng_key=jax.random.PRNGKey(1))
    assert idata.posterior["position"].shape == (1, 100, 2)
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
    assert one.posterior["position"].shape == (1, 20, 2)
    np.testing.assert_array_equal(one.posterior["pose"].values[0],
                                  np.asarray(r.poses)[1][one.sample_stats["particle"].values[0]])


def test_hgplvm_positions_are_dicts_of_nodes_and_free_parameters(model):
    """An H-GPLVM position is a dict: one variable per node, in the model's
    order, then the 2D pelvis offset (a scalar: no extra dim); the chain's
    poses are each walker decoded by its activity."""
    ortho = Orthographic2D()
    flat2d = model.with_observation_model(ortho)
    obs = observe(ortho.render(model.training_markers()[0]))
    r = se.make(flat2d, num_walkers=38, num_steps=2, activity=1).run(jax.random.PRNGKey(0), obs)
    idata = diagnostics.to_inference_data(r, model=flat2d)
    post = idata.posterior
    assert list(post.data_vars) == [*model.nodes, "pelvis_offset", "pose"]
    assert post["root"].dims == ("chain", "draw", "root_dim") and post["root"].shape == (38, 2, 2)
    assert post["pelvis_offset"].dims == ("chain", "draw") and post["pelvis_offset"].shape == (38, 2)
    np.testing.assert_array_equal(post["pelvis_offset"].values[:, -1], np.asarray(r.particles["pelvis_offset"]))
    np.testing.assert_allclose(post["pose"].values[:, -1], np.asarray(r.poses), rtol=1e-4, atol=1e-3)
    np.testing.assert_array_equal(idata.constant_data["walker_activity"].values, 1)
    flat = diagnostics.to_inference_data(r, model=flat2d, chain=False)
    assert list(flat.posterior.data_vars) == [*model.nodes, "pelvis_offset", "activity", "pose"]
    unordered = diagnostics.to_inference_data(r, chain=False)  # without the model: the dict's own order
    assert set(unordered.posterior.data_vars) == set(flat.posterior.data_vars)
    np.testing.assert_array_equal(flat.posterior["activity"].values, 1)
