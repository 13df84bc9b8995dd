"""Adaptive tempered SMC (BlackJAX): toy posteriors and evidence against closed
forms, the bimodal toy, a mixture target, prior-draw starts, seeding,
counting, the protocol, and the shared log-density on the H-GPLVM."""

import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import multivariate_normal
from toy_models import ShiftToy, ToyModel, TwoRootToy, toy_observation

from hgp_ppl.observation import Orthographic2D, observe
from samplers import base, smc
from samplers import emcee as se

pytest.importorskip("blackjax")


def weighted_moments(r):
    w, x = np.asarray(r.weights, np.float64), np.asarray(r.particles, np.float64)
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
    assert r.particles.shape == (2000, 2)
    np.testing.assert_array_equal(np.asarray(r.components), 0)  # a plain target: one component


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
    independent draws decide it.  Over 20 seeds (from prior draws) the
    right-hand mass was 0.493 ± 0.026 (the ESS would say ± 0.017) and the final
    ESS 690 to 1000: allow 4 × 0.025, and an ESS over 600."""
    toy = ToyModel(lik_var=0.05, modes=[[-2.0, 0.0], [2.0, 0.0]])
    r = smc.make(toy, num_particles=1000, num_mcmc_steps=5).run(jax.random.PRNGKey(0),
                                                               toy_observation([0.0, 0.0]))
    w, x = np.asarray(r.weights), np.asarray(r.particles)
    ess = 1.0 / np.sum(w**2)
    right = float(w[x[:, 0] > 0].sum())
    assert ess > 600
    assert abs(right - 0.5) < 4 * 0.025, (right, ess)
    near = np.min(np.linalg.norm(x[:, None] - np.array([[-2, 0], [2, 0]]), axis=-1), 1)
    assert np.sum(w * (near < 1.0)) > 0.99


def integrated_time(chain):
    import emcee

    return emcee.autocorr.integrated_time(chain, quiet=True).max()


def two_root_closed_form(point):
    """TwoRootToy (prior N(c_a, I), c = (∓2, 0), likelihood exp(-|x - o|²/(2·0.25))):
    per component the evidence Z_a = 2π·0.25 · N(o | c_a, 1.25 I) and the
    posterior mean (4 o + c_a) / 5; the mixture's evidence is (Z_0 + Z_1) / 2."""
    centres = np.array([[-2.0, 0.0], [2.0, 0.0]])
    log_z = np.array([np.log(2 * np.pi * 0.25) + multivariate_normal(c, 1.25 * np.eye(2)).logpdf(point)
                      for c in centres])
    mass = np.exp(log_z - np.logaddexp(*log_z))
    return mass, np.logaddexp(*log_z) - np.log(2), (4 * np.asarray(point) + centres) / 5


def test_emcee_and_smc_on_a_mixture_and_on_a_plain_target():
    """Both samplers run on TwoRootToy with every component in
    ``Result.components``: emcee one ensemble per component (each on its
    component's posterior, pooled with equal weights), SMC one particle set
    whose weights move the mass to the components as their evidence says.  A
    plain target (ToyModel) is its own single component: ``activity=None``
    works and is ``activity=0``."""
    toy = TwoRootToy()
    point = np.array([0.5, 0.0])
    obs = toy_observation(point)
    mass, log_z, means = two_root_closed_form(point)  # mass ≈ (0.17, 0.83)

    r = se.make(toy, num_walkers=16, num_steps=300).run(jax.random.PRNGKey(0), obs)
    comps = np.asarray(r.components)
    assert comps.tolist() == [0] * 16 + [1] * 16
    np.testing.assert_allclose(np.asarray(r.weights), 1 / 32)  # pooled, not weighed by evidence
    chain = np.asarray(r.info.chain)[100:]  # (S, W, 2)
    for a in (0, 1):
        c = chain[:, comps == a]
        n = c.shape[0] * c.shape[1] / integrated_time(c)
        assert np.all(np.abs(c.reshape(-1, 2).mean(0) - means[a]) < 4 * np.sqrt(0.2 / n)), (a, c.mean((0, 1)))

    s = smc.make(toy, num_particles=1000, num_mcmc_steps=5).run(jax.random.PRNGKey(0), obs)
    comps, w = np.asarray(s.components), np.asarray(s.weights, np.float64)
    assert set(np.unique(comps)) == {0, 1}  # 500 each at the start, resampled since
    w = w / w.sum()
    right = w[comps == 1].sum()
    # Over 20 seeds: 0.837 ± 0.018 (closed form 0.832), log-evidence ± 0.038: allow 4 spreads
    assert abs(right - mass[1]) < 0.08, (right, mass)
    for a in (0, 1):
        wa = w[comps == a] / w[comps == a].sum()
        m = wa @ np.asarray(s.particles, np.float64)[comps == a]
        ess = 1 / np.sum(wa**2)
        assert ess > 20 and np.all(np.abs(m - means[a]) < 4 * np.sqrt(0.2 / ess)), (a, m, ess)
    stages = int(np.asarray(s.info.active).sum())
    assert abs(float(np.asarray(s.info.log_evidence)[stages - 1]) - log_z) < 0.16

    plain = ToyModel()
    for sampler, options in (("emcee", {"num_walkers": 8, "num_steps": 5}),
                             ("smc", {"num_particles": 64, "num_mcmc_steps": 2})):
        none = base.make(sampler, plain, activity=None, **options).run(jax.random.PRNGKey(2), obs)
        zero = base.make(sampler, plain, activity=0, **options).run(jax.random.PRNGKey(2), obs)
        np.testing.assert_array_equal(np.asarray(none.components), 0)
        assert none.components.shape == none.weights.shape
        np.testing.assert_array_equal(np.asarray(none.particles), np.asarray(zero.particles))
        assert np.all(np.isfinite(np.asarray(none.poses)))


def test_initial_particles_are_prior_draws_of_each_component():
    """Each particle is a draw from its component's prior (TwoRootToy:
    N((∓2, 0), I)), the particles split as evenly as they go; the initial
    weights give each component its mixture weight 1/2 (uniform when the split
    is exact) and the log-evidence starts at 0."""
    toy = TwoRootToy()
    obs = toy_observation([0.5, 0.0])
    n = 2001  # 1001 + 1000
    state = smc.make(toy, num_particles=n).init(jax.random.PRNGKey(0), obs)
    comps, w = np.asarray(state.particles["component"]), np.asarray(state.weights, np.float64)
    x = np.asarray(state.particles["position"])
    assert x.shape == (n, 2) and comps.tolist() == [0] * 1001 + [1] * 1000
    np.testing.assert_allclose([w[comps == 0].sum(), w[comps == 1].sum()], 0.5, rtol=1e-5)
    np.testing.assert_allclose(w[comps == 0], w[0], rtol=1e-6)
    assert abs(float(state.log_evidence)) < 1e-5 and float(state.tempering) == 0.0
    for a, centre in ((0, [-2.0, 0.0]), (1, [2.0, 0.0])):
        xa = x[comps == a]
        m = len(xa)
        assert np.all(np.abs(xa.mean(0) - centre) < 4 * np.sqrt(1.0 / m)), (a, xa.mean(0))
        assert np.all(np.abs(xa.var(0) - 1.0) < 4 * np.sqrt(2.0 / m)), (a, xa.var(0))
    one = smc.make(toy, num_particles=64, activity=1).init(jax.random.PRNGKey(0), obs)
    np.testing.assert_array_equal(np.asarray(one.particles["component"]), 1)
    np.testing.assert_allclose(np.asarray(one.weights), 1 / 64, rtol=1e-5)


CALLS = []


class CountingToy(ToyModel):
    def log_likelihood(self, x, observation):
        jax.debug.callback(lambda v: CALLS.append(1), x[0])  # per particle under vmap
        return super().log_likelihood(x, observation)


@pytest.fixture(scope="module")
def small():
    """One small sampler for the protocol tests (one compilation), counting its
    log-likelihood calls."""
    return smc.make(CountingToy(), num_particles=64, num_mcmc_steps=2, budget=64 * (2 + 3) * 3 + 50)


def test_same_key_same_result_different_key_different(small):
    obs = toy_observation([0.5, 0.5])
    a, b = small.run(jax.random.PRNGKey(3), obs), small.run(jax.random.PRNGKey(3), obs)
    np.testing.assert_array_equal(a.particles, b.particles)
    np.testing.assert_array_equal(a.weights, b.weights)
    c = small.run(jax.random.PRNGKey(4), obs)
    assert not np.allclose(a.particles, c.particles)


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
    assert float(state.tempering) == 0.0 and state.particles["position"].shape == (64, 2)
    np.testing.assert_array_equal(np.asarray(state.particles["component"]), 0)
    # prior draws of the one component: uniform initial weights, log-evidence 0
    np.testing.assert_allclose(np.asarray(state.weights), 1 / 64, rtol=1e-5)
    assert abs(float(state.log_evidence)) < 1e-5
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
    assert out.particles.shape == (2, 64, 2) and out.weights.shape == (2, 64) and out.components.shape == (2, 64)
    one = small.run(keys[1], toy_observation([2, -1]))
    np.testing.assert_allclose(out.expected_pose[1], one.expected_pose, atol=1e-4)
    assert int(out.logdensity_evaluations[1]) == int(one.logdensity_evaluations)
    again = small.run_frames(jax.random.PRNGKey(1), obs)  # one key: split into one per frame
    np.testing.assert_array_equal(again.particles, out.particles)


def test_a_free_parameter_is_tempered_from_its_prior():
    """A position with an extra entry under its own proper prior (the 2D pelvis
    offset's kind; here ShiftToy's shift, N(0, 9)) starts at prior draws and is
    tempered with the rest: the weighted moments of (x0, x1, shift) match the
    closed-form posterior."""
    toy = ShiftToy()
    point = np.array([1.3, -0.7])
    r = smc.make(toy, num_particles=2000, num_mcmc_steps=5).run(jax.random.PRNGKey(0), toy_observation(point))
    w = np.asarray(r.weights, np.float64)
    w /= w.sum()
    ess = 1.0 / np.sum(w**2)
    assert ess > 500
    assert r.particles["shift"].shape == (2000,) and r.particles["x"].shape == (2000, 2)
    z = np.concatenate([np.asarray(r.particles["x"], np.float64),
                        np.asarray(r.particles["shift"], np.float64)[:, None]], -1)
    mean, cov = toy.posterior_moments(point)
    for i in range(3):
        m, var = w @ z[:, i], cov[i, i]
        assert abs(m - mean[i]) < 4 * np.sqrt(var / ess), (i, m, mean[i])
        assert abs(w @ (z[:, i] - m) ** 2 - var) < 4 * var * np.sqrt(2 / ess), (i, w @ (z[:, i] - m) ** 2, var)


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
    with pytest.raises(ValueError, match="out of range"):
        smc.make(TwoRootToy(), activity=2)
    with pytest.raises(ValueError, match="1 particles for 2 components"):
        smc.make(TwoRootToy(), num_particles=1)


# ---------------------------------------------------------------- on the H-GPLVM


def test_prior_plus_likelihood_is_the_models_logdensity(model, walk35):
    """SMC tempers between the component's own log-prior and log-likelihood:
    their sum is the component's log-density, for a fixed or a traced (per
    particle) component.  References are jitted with the model as an argument,
    as SMC compiles it (see test_emcee for the float32 rounding otherwise)."""
    truth = model.markers(jnp.asarray(walk35.poses[10]))
    obs = observe(truth)

    def tempered(m, o):
        def both(p):
            lp, ll = smc.tempering_fns(m, o)
            return lp(p), ll(p)
        return both

    ref = jax.jit(lambda m, p, a, o: (m.log_prior_given(p, a), m.log_likelihood(p, o)))
    one = jax.jit(lambda m, p, o: tempered(m, o)(p))
    (p3, a3), (p55, a55) = model.training_position(3), model.training_position(55)
    for p, a in ((p3, a3), (p55, a55)):
        (lp, ll), (rp, rl) = one(model, {"position": p, "component": jnp.asarray(a, jnp.int32)}, obs), \
            ref(model, p, a, obs)
        np.testing.assert_allclose(float(lp), float(rp), rtol=1e-5, atol=1e-4)
        np.testing.assert_allclose(float(ll), float(rl), rtol=1e-5, atol=1e-4)
        np.testing.assert_allclose(float(lp + ll), float(rp + rl), rtol=1e-5, atol=1e-4)
    # A batch of particles, each with its own component (batched, the float32
    # GP variances round differently again: ~3e-4 relative here); each gets its
    # own component's prior, far from the other's.
    batch = {"position": jax.tree.map(lambda *x: jnp.stack(x), p3, p55), "component": jnp.asarray([a3, a55])}
    lp, ll = jax.jit(lambda m, b, o: jax.vmap(tempered(m, o))(b))(model, batch, obs)
    for i, (p, a) in enumerate(((p3, a3), (p55, a55))):
        rp, rl = ref(model, p, a, obs)
        np.testing.assert_allclose(float(lp[i] + ll[i]), float(rp + rl), rtol=2e-3)
        other, _ = ref(model, p, 1 - a, obs)
        assert abs(float(lp[i] - other)) > 1.0
    # 2D: the pelvis offset's proper prior N(0, 50²) is in the tempered prior
    ortho = Orthographic2D()
    flat2d = model.with_observation_model(ortho)
    obs2 = observe(ortho.render(truth))
    p = dict(p3, pelvis_offset=jnp.asarray(12.0))
    part = {"position": p, "component": jnp.asarray(a3, jnp.int32)}
    (lp, ll), (rp, rl) = one(flat2d, part, obs2), ref(flat2d, p, a3, obs2)
    np.testing.assert_allclose(float(lp + ll), float(rp + rl), rtol=1e-5, atol=1e-4)
    lp0, _ = one(flat2d, {**part, "position": dict(p, pelvis_offset=jnp.asarray(0.0))}, obs2)
    np.testing.assert_allclose(float(lp - lp0), -0.5 * (12.0 / 50.0) ** 2, rtol=1e-3)


def test_initial_particles_are_prior_draws(model):
    """On the (2D) H-GPLVM, SMC's initial particles are prior draws of their
    activity: every node below the root is its conditional given its parent
    (standardised residuals N(0, 1)), every root lies within a few bandwidths
    of one of its own activity's training root latents (the kernel density),
    the pelvis offset is N(0, 50²); the weights are uniform."""
    flat2d = model.with_observation_model(Orthographic2D())
    obs = observe(Orthographic2D().render(model.training_markers()[0]))
    n = 128
    state = smc.make(flat2d, num_particles=n).init(jax.random.PRNGKey(0), obs)
    np.testing.assert_allclose(np.asarray(state.weights), 1 / n, rtol=1e-3)
    comps = np.asarray(state.particles["component"])
    assert comps.tolist() == [0] * (n // 2) + [1] * (n // 2)
    assert abs(float(state.log_evidence)) < 1e-3  # log mean w = log 1
    pos = state.particles["position"]
    assert set(pos) == set(model.nodes) | {"pelvis_offset"}
    cond = jax.jit(jax.vmap(model.conditional, in_axes=(None, 0, 0)), static_argnums=0)
    z = []
    for node in model.nodes[1:]:
        mean, var = cond(node, pos[model.parent(node)], jnp.asarray(comps))
        z.append(np.asarray((pos[node] - mean) / jnp.sqrt(var)).ravel())
    z = np.concatenate(z)
    assert np.abs(z.mean()) < 4 / np.sqrt(z.size) and abs(z.var() - 1) < 4 * np.sqrt(2 / z.size), (z.mean(), z.var())
    roots = np.asarray(pos[model.root])
    for a in (0, 1):
        own = np.asarray(model.trained.root_latents[a])
        d = np.min(np.linalg.norm(roots[comps == a][:, None] - own[None], axis=-1), 1)
        assert d.max() < 5 * model.root_bandwidth, (a, d.max())
    off = np.asarray(pos["pelvis_offset"])
    assert abs(off.mean()) < 4 * 50 / np.sqrt(n) and abs(off.var() - 2500) < 4 * 2500 * np.sqrt(2 / n)
