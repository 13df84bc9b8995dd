"""Adaptive tempered SMC (BlackJAX): toy posteriors and evidence against closed
forms, the bimodal toy, seeding, counting, the protocol, and the shared
log-density on the H-GPLVM."""

import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import multivariate_normal
from toy_models import ToyModel, toy_observation

from hgp_ppl.observation import Orthographic2D, observe
from samplers import base, smc

pytest.importorskip("blackjax")


def weighted_moments(r):
    w, x = np.asarray(r.weights, np.float64), np.asarray(r.particles["root"], np.float64)
    w = w / w.sum()
    mean = w @ x
    cov = (w[:, None] * (x - mean)).T @ (x - mean)
    return mean, cov, 1.0 / np.sum(w**2)


@pytest.fixture(scope="module")
def gaussian_run():
    toy = ToyModel(prior_var=4.0, lik_var=0.25)
    point = np.array([1.3, -0.7])
    s = smc.make(toy, num_particles=2000, num_mcmc_steps=5)
    return toy, point, s, s.run(jax.random.PRNGKey(0), toy_observation(point))


def test_recovers_the_gaussian_posterior_within_monte_carlo_error(gaussian_run):
    """Tolerance: 4 standard errors with the ESS of the final weights as the sample
    size (over 30 seeds the spread of the estimates was within that SE: 0.010
    against 0.012 for the mean, 0.006 against 0.008 for the variance)."""
    toy, point, _, r = gaussian_run
    mean, cov = toy.posterior_moments(point)
    got_mean, got_cov, ess = weighted_moments(r)
    assert ess > 1000
    se_mean = np.sqrt(np.diag(cov) / ess)
    assert np.all(np.abs(got_mean - mean) < 4 * se_mean), (got_mean, mean, se_mean)
    se_cov = np.sqrt((np.outer(np.diag(cov), np.diag(cov)) + cov**2) / ess)
    assert np.all(np.abs(got_cov - cov) < 4 * se_cov), (got_cov, cov, se_cov)
    np.testing.assert_allclose(float(jnp.sum(r.weights)), 1.0, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(r.expected_pose), got_mean, atol=1e-4)


def test_tempering_schedule_and_evidence(gaussian_run):
    _, point, _, r = gaussian_run
    active = np.asarray(r.info.active)
    n = int(active.sum())
    assert 2 <= n < 20 and active[:n].all() and not active[n:].any()
    lam = np.asarray(r.info.tempering)[:n]
    assert np.all(np.diff(lam) > 0) and lam[-1] == 1.0
    # λ is chosen for ESS = N/2 on the particles before they move; the weights
    # land on the moved particles, so the ESS after a stage is near, not at, N/2
    ess = np.asarray(r.info.ess)[:n]
    assert np.all((ess > 0.4 * 2000) & (ess <= 2000)), ess
    assert np.all((np.asarray(r.info.acceptance)[:n] > 0.05) & (np.asarray(r.info.acceptance)[:n] < 1))
    # Z = ∫ N(x | 0, 4I) exp(-|x - o|² / (2·0.25)) dx = 2π·0.25 · N(o | 0, 4.25 I).
    # Over 30 seeds: mean -3.083, spread 0.041: allow 4 spreads.
    log_z = np.log(2 * np.pi * 0.25) + multivariate_normal(np.zeros(2), 4.25 * np.eye(2)).logpdf(point)
    assert abs(float(np.asarray(r.info.log_evidence)[n - 1]) - log_z) < 0.16


def test_bimodal_toy_puts_half_the_mass_on_each_mode():
    """The mass per mode is settled early in the tempering, once the modes part
    and the random walk cannot cross; the final ESS overstates how many
    independent draws decide it.  Over 30 seeds the right-hand mass was
    0.499 ± 0.025 (the ESS would say ± 0.016): allow 4 × 0.025."""
    toy = ToyModel(lik_var=0.05, modes=[[-2.0, 0.0], [2.0, 0.0]])
    r = smc.make(toy, num_particles=1000, num_mcmc_steps=5).run(jax.random.PRNGKey(0),
                                                               toy_observation([0.0, 0.0]))
    w, x = np.asarray(r.weights), np.asarray(r.particles["root"])
    ess = 1.0 / np.sum(w**2)
    right = float(w[x[:, 0] > 0].sum())
    assert ess > 800
    assert abs(right - 0.5) < 4 * 0.025, (right, ess)
    near = np.min(np.linalg.norm(x[:, None] - np.array([[-2, 0], [2, 0]]), axis=-1), 1)
    assert np.sum(w * (near < 1.0)) > 0.99


CALLS = []


class CountingToy(ToyModel):
    def log_likelihood(self, marker_positions, observation, trace=None):
        jax.debug.callback(lambda x: CALLS.append(1), marker_positions[0, 0])  # per particle under vmap
        return super().log_likelihood(marker_positions, observation, trace)


@pytest.fixture(scope="module")
def small():
    """One small sampler for the protocol tests (one compilation), counting its
    log-likelihood calls."""
    return smc.make(CountingToy(), num_particles=64, num_mcmc_steps=2, budget=64 * (2 + 3) * 3 + 50)


def test_same_key_same_result_different_key_different(small):
    obs = toy_observation([0.5, 0.5])
    a, b = small.run(jax.random.PRNGKey(3), obs), small.run(jax.random.PRNGKey(3), obs)
    np.testing.assert_array_equal(a.particles["root"], b.particles["root"])
    np.testing.assert_array_equal(a.weights, b.weights)
    c = small.run(jax.random.PRNGKey(4), obs)
    assert not np.allclose(a.particles["root"], c.particles["root"])


def test_evaluations_are_counted_by_calls(small):
    """Per stage and particle: choose λ, start the walk, one per proposal, new
    weights: num_mcmc_steps + 3 log-likelihood evaluations."""
    jax.effects_barrier()
    CALLS.clear()
    r = small.run(jax.random.PRNGKey(0), toy_observation([1.0, 1.0]))
    jax.effects_barrier()
    stages = int(np.asarray(r.info.active).sum())
    assert int(r.logdensity_evaluations) == 64 * (2 + 3) * stages
    assert len(CALLS) == int(r.logdensity_evaluations)


def test_init_and_step_give_the_protocol(small):
    obs = toy_observation([3.0, -3.0])
    state = small.init(jax.random.PRNGKey(0), obs)
    assert float(state.tempering) == 0.0 and state.particles["root"].shape == (64, 2)
    # the toy's prior is not the training grid plus noise: the initial weights correct for it
    assert 1.0 / float(jnp.sum(state.weights**2)) < 64
    lams = []
    for i in range(4):
        state, info = small.step(jax.random.PRNGKey(i), state)
        lams.append(float(state.tempering))
    # the budget allows 3 stages: the third jumps to λ = 1, the fourth is a no-op
    assert lams[2] == 1.0 and lams[3] == 1.0 and 0 < lams[0] < lams[1] < 1
    assert not bool(info.active)
    r = small.run(jax.random.PRNGKey(0), obs)
    assert r.info.tempering.shape == (3,) and float(r.info.tempering[-1]) == 1.0
    assert int(r.logdensity_evaluations) == 64 * (2 + 3) * 3
    assert base.make("smc", ToyModel(), num_particles=10).name == "smc"


def test_run_frames_is_run_vmapped(small):
    obs = jax.tree.map(lambda *x: jnp.stack(x), toy_observation([0, 0]), toy_observation([2, -1]))
    keys = jax.random.split(jax.random.PRNGKey(1), 2)
    out = small.run_frames(keys, obs)
    assert out.particles["root"].shape == (2, 64, 2) and out.weights.shape == (2, 64)
    one = small.run(keys[1], toy_observation([2, -1]))
    np.testing.assert_allclose(out.expected_pose[1], one.expected_pose, atol=1e-4)
    assert int(out.logdensity_evaluations[1]) == int(one.logdensity_evaluations)
    again = small.run_frames(jax.random.PRNGKey(1), obs)  # one key: split into one per frame
    np.testing.assert_array_equal(again.particles["root"], out.particles["root"])


class ShiftToy(ToyModel):
    """The Gaussian toy whose observation model asks for an extra particle
    parameter, a shift of the first coordinate, flat under the prior: the point
    seen is (x0 + shift, x1).  Then x0 keeps its prior N(0, 4), shift | x0 is
    N(o0 − x0, 0.25), so shift ~ N(o0, 4.25), and x1 has the toy's posterior."""

    def particle_parameters(self, observation):
        return {"shift": (observation.points[0, 0], 3.0)}  # a reference wider than the posterior

    def log_likelihood(self, marker_positions, observation, trace=None):
        shift = 0.0 if trace is None or "shift" not in trace else trace["shift"]
        x = marker_positions[0].at[0].add(shift)
        return -0.5 * jnp.sum((x - observation.points[0]) ** 2) / self.lik_var


def test_extra_parameters_are_tempered_from_a_reference():
    toy = ShiftToy()
    point = np.array([1.3, -0.7])
    r = smc.make(toy, num_particles=2000, num_mcmc_steps=5).run(jax.random.PRNGKey(0), toy_observation(point))
    w = np.asarray(r.weights, np.float64)
    w /= w.sum()
    ess = 1.0 / np.sum(w**2)
    x, shift = np.asarray(r.particles["root"], np.float64), np.asarray(r.particles["shift"], np.float64)
    assert shift.shape == (2000,)
    _, cov = toy.posterior_moments(point)
    for v, mean, var in ((x[:, 0], 0.0, 4.0), (shift, point[0], 4.25), (x[:, 1], point[1] / 0.25 / 4.25, cov[1, 1])):
        m = w @ v
        assert abs(m - mean) < 4 * np.sqrt(var / ess), (m, mean)
        assert abs(w @ (v - m) ** 2 - var) < 4 * var * np.sqrt(2 / ess), (w @ (v - m) ** 2, var)


def test_missing_blackjax_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "blackjax", None)
    with pytest.raises(ImportError, match=r"hgp-ppl\[smc\]"):
        smc.make(ToyModel())


def test_guard_rails():
    with pytest.raises(ValueError, match="less than one stage"):
        smc.make(ToyModel(), num_particles=100, num_mcmc_steps=5, budget=700)
    with pytest.raises(ValueError, match="target_ess"):
        smc.make(ToyModel(), target_ess=1.5)
    with pytest.raises(ValueError, match="out of range"):
        smc.make(ToyModel(), activity=2)


# ---------------------------------------------------------------- on the H-GPLVM


def test_prior_plus_likelihood_is_the_models_logdensity(model, walk35):
    truth = model.markers(jnp.asarray(walk35.poses[10]))
    obs = observe(truth)
    lp, ll = smc.logprior_fn(model), smc.loglikelihood_fn(model, obs)
    tp, tl = smc.tempering_fns(model, obs)  # no extra parameters in 3D: the same pair
    both = jax.jit(lambda t: (lp(t) + ll(t), tp(t) + tl(t), model.logdensity(t, obs)))
    for i in (3, 55):
        got, tempered, ref = both(model.training_trace(i))
        np.testing.assert_allclose(float(got), float(ref), rtol=1e-6, atol=1e-5)
        np.testing.assert_allclose(float(tempered), float(ref), rtol=1e-6, atol=1e-5)
    # 2D: the pelvis offset's reference cancels between the tempered prior and likelihood
    ortho = Orthographic2D()
    flat2d = model.with_observation_model(ortho)
    obs2 = observe(ortho.render(truth))
    tp, tl = smc.tempering_fns(flat2d, obs2)
    t = dict(model.training_trace(3), pelvis_offset=jnp.asarray(12.0))
    got, ref, prior, model_prior = jax.jit(
        lambda t: (tp(t) + tl(t), flat2d.logdensity(t, obs2), tp(t), lp(t)))(t)
    np.testing.assert_allclose(float(got), float(ref), rtol=1e-5, atol=1e-3)
    assert float(prior) != float(model_prior)  # the reference is really in there


def test_initial_particles_are_prior_draws(model):
    """Training root latent + N(0, h²) with h the model's root bandwidth is the
    root prior itself, and the nodes below are drawn from their conditionals:
    the importance weights to the prior are uniform."""
    obs = observe(model.training_markers()[0])
    exact = smc.make(model, num_particles=64, init_scale=model.root_bandwidth)
    state = exact.init(jax.random.PRNGKey(0), obs)
    np.testing.assert_allclose(np.asarray(state.weights), 1 / 64, rtol=1e-3)
    assert set(np.unique(np.asarray(state.particles["activity"]))) == {0, 1}
    assert abs(float(state.log_evidence)) < 1e-3  # log mean w = log 1
