"""NUTS and MALA (samplers/mcmc.py, BlackJAX): the Gaussian toy's posterior
against its closed form, exact counting of log-density-and-gradient calls,
the budget, guard rails, seeding, the (chain, draw) layout, and run_frames on
the H-GPLVM."""

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from toy_models import ToyModel, TwoRootToy, toy_observation

from hgp_ppl.observation import observe
from samplers import base, mcmc

pytest.importorskip("blackjax")

CHAINS, WARMUP, SAMPLES = 4, 200, 500
POINT = np.array([1.3, -0.7])


def ess_and_rhat(draws):
    """ArviZ's bulk ESS and R-hat per coordinate of draws (chains, draws, D)."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=FutureWarning)
        import arviz as az
    data = az.convert_to_dataset({"x": draws})
    return np.asarray(az.ess(data)["x"]), np.asarray(az.rhat(data)["x"])


@pytest.fixture(scope="module", params=["nuts", "mala"])
def gaussian(request):
    """One sampler per kind on the Gaussian toy (one compilation each) and its run."""
    toy = ToyModel(prior_var=4.0, lik_var=0.25)
    s = base.make(request.param, toy, num_chains=CHAINS, num_warmup=WARMUP, num_samples=SAMPLES)
    return request.param, toy, s, s.run(jax.random.PRNGKey(0), toy_observation(POINT))


def test_draws_match_the_closed_form_posterior(gaussian):
    """Mean and variance of the pooled draws within 4 Monte Carlo standard
    errors, with ArviZ's ESS (of x for the mean, of (x − mean)² for the
    variance) as the sample size; the chains are reshaped (chain, draw) as the
    module docstring says, and agree (R-hat < 1.02)."""
    kind, toy, _, r = gaussian
    mean, cov = toy.posterior_moments(POINT)
    var = np.diag(cov)
    x = np.asarray(r.particles, np.float64)
    assert x.shape == (CHAINS * SAMPLES, 2) and np.all(np.isfinite(x))
    chains = x.reshape(CHAINS, SAMPLES, 2)
    ess, rhat = ess_and_rhat(chains)
    assert np.all(ess > 300) and np.all(rhat < 1.02), (kind, ess, rhat)
    got = x.mean(0)
    assert np.all(np.abs(got - mean) < 4 * np.sqrt(var / ess)), (kind, got, mean, ess)
    ess2, _ = ess_and_rhat((chains - got) ** 2)
    got_var = x.var(0)
    # SE of a Gaussian's sample variance: var · sqrt(2 / n)
    assert np.all(np.abs(got_var - var) < 4 * var * np.sqrt(2 / ess2)), (kind, got_var, var, ess2)
    np.testing.assert_allclose(np.asarray(r.weights), 1 / (CHAINS * SAMPLES), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(r.expected_pose), got, atol=1e-4)
    np.testing.assert_array_equal(np.asarray(r.components), 0)
    # info: one row per step, one column per chain; the adapted step is kept frozen
    info = r.info
    assert info.active.shape == (WARMUP + SAMPLES, CHAINS) and np.asarray(info.active).all()
    assert np.asarray(info.warmup).sum() == WARMUP
    h = np.asarray(info.step_size)[WARMUP:]
    np.testing.assert_array_equal(h, np.broadcast_to(h[0], h.shape))
    acc = np.asarray(info.acceptance_rate)[WARMUP:].mean()
    target = 0.8 if kind == "nuts" else 0.574
    assert target - 0.15 < acc < min(1.0, target + 0.2), (kind, acc)
    # the count, recomputed from info: one initial evaluation per chain + each step's cost
    assert int(r.logdensity_evaluations) == CHAINS + int(np.asarray(info.integration_steps).sum())
    if kind == "mala":
        np.testing.assert_array_equal(np.asarray(info.integration_steps), 1)
        assert not np.asarray(info.divergent).any()


def test_same_key_same_result_different_key_different(gaussian):
    _, _, s, r = gaussian
    obs = toy_observation(POINT)
    again = s.run(jax.random.PRNGKey(0), obs)
    np.testing.assert_array_equal(np.asarray(r.particles), np.asarray(again.particles))
    np.testing.assert_array_equal(np.asarray(r.info.step_size), np.asarray(again.info.step_size))
    assert int(r.logdensity_evaluations) == int(again.logdensity_evaluations)
    other = s.run(jax.random.PRNGKey(1), obs)
    assert not np.allclose(np.asarray(r.particles), np.asarray(other.particles))


CALLS = []


class CountingToy(ToyModel):
    def log_likelihood(self, x, observation):
        jax.debug.callback(lambda v: CALLS.append(1), x[0])  # once per log-density-and-gradient call
        return super().log_likelihood(x, observation)


@pytest.mark.parametrize("kind, options", [("nuts", {"max_num_doublings": 5}), ("mala", {})])
def test_evaluations_are_counted_by_calls(kind, options):
    """A target that counts its own calls (one chain: under vmap a batched
    while_loop would run the body for chains already done)."""
    s = base.make(kind, CountingToy(), num_chains=1, num_warmup=30, num_samples=20, **options)
    obs = toy_observation([1.0, 1.0])
    for key in (0, 1):
        jax.effects_barrier()
        CALLS.clear()
        r = s.run(jax.random.PRNGKey(key), obs)
        jax.effects_barrier()
        assert len(CALLS) == int(r.logdensity_evaluations) == 1 + int(np.asarray(r.info.integration_steps).sum())
    if kind == "mala":
        assert int(r.logdensity_evaluations) == 1 + 30 + 20
    else:
        assert np.asarray(r.info.integration_steps).max() <= 2**5 - 1
    state = s.init(jax.random.PRNGKey(0), obs)
    jax.effects_barrier()
    CALLS.clear()
    new, info = s.step(jax.random.PRNGKey(0), state)
    jax.effects_barrier()
    assert len(CALLS) == int(info.integration_steps[0]) and int(new.evaluations[0]) == 1 + len(CALLS)


@pytest.mark.parametrize("kind, options, budget", [
    ("nuts", {"max_num_doublings": 5}, 300),  # 150 a chain; a step may take 31
    ("mala", {}, 2 * 41),  # 41 a chain: the initial evaluation and 40 of the 50 steps
])
def test_budget_is_never_exceeded(kind, options, budget):
    s = base.make(kind, ToyModel(), num_chains=2, num_warmup=30, num_samples=20, budget=budget, **options)
    for key in range(2):
        r = s.run(jax.random.PRNGKey(key), toy_observation([0.5, 0.5]))
        evals = int(r.logdensity_evaluations)
        active = np.asarray(r.info.active)
        assert evals <= budget and not active.all(), (evals, active.sum(0))
        assert evals == 2 + int(np.asarray(r.info.integration_steps).sum())
        # a chain stops for good: its active steps come first, and a stopped step costs nothing
        for k in range(2):
            n = active[:, k].sum()
            assert active[:n, k].all() and not active[n:, k].any()
            assert np.all(np.asarray(r.info.integration_steps)[n:, k] == 0)
        assert np.all(np.isfinite(np.asarray(r.particles)))
    if kind == "mala":
        np.testing.assert_array_equal(active.sum(0), 40)


def test_budget_errors_and_bad_options():
    toy = ToyModel()
    with pytest.raises(base.BudgetError, match="less than one step of every chain"):
        base.make("nuts", toy, num_chains=2, max_num_doublings=5, budget=2 * 32 - 1)
    with pytest.raises(base.BudgetError, match="less than one step"):
        base.make("mala", TwoRootToy(), num_chains=2, budget=7)
    with pytest.raises(base.BudgetError, match="less than one NUTS step"):
        base.budget_options("nuts", TwoRootToy(), particles=3, layers=10)
    assert isinstance(base.BudgetError("x"), ValueError)
    for kind, options, match in [
        ("nuts", {"num_chains": 0}, "num_chains must be an integer >= 1"),
        ("nuts", {"num_samples": 0}, "num_samples"),
        ("mala", {"num_warmup": -1}, "num_warmup"),
        ("nuts", {"num_warmup": 2.5}, "num_warmup"),
        ("nuts", {"step_size": -0.1}, "step_size"),
        ("mala", {"target_acceptance": 1.0}, "target_acceptance"),
        ("nuts", {"max_num_doublings": 0}, "max_num_doublings"),
        ("mala", {"max_num_doublings": 4}, "NUTS option"),
        ("nuts", {"budget": 0}, "budget"),
        ("nuts", {"activity": 1}, "out of range"),
        ("mala", {"kind": "nuts"}, "kind"),
    ]:
        with pytest.raises(ValueError, match=match):
            base.make(kind, toy, **options)
    with pytest.raises(ValueError, match="kind"):
        mcmc.MCMCConfig(kind="hmc")


def test_budget_options_fit_the_worst_case():
    """APF's particles × layers as chains × steps whose worst case fits."""
    toy = TwoRootToy()
    nuts = base.budget_options("nuts", toy)  # 1000: 250 a chain, (250 - 1) // 15 = 16 steps
    assert nuts == {"num_chains": 2, "num_warmup": 8, "num_samples": 8, "budget": 1000, "max_num_doublings": 4}
    mala = base.budget_options("mala", toy, particles=50, layers=4)  # 200: 50 a chain, 49 steps
    assert mala == {"num_chains": 2, "num_warmup": 24, "num_samples": 25, "budget": 200}
    assert base.budget_options("mala", toy, particles=1, layers=6)["num_chains"] == 1  # 2 chains do not fit
    for kind, opts in (("nuts", nuts), ("mala", mala)):
        config = mcmc.MCMCConfig(kind=kind, **opts)
        chains = config.num_chains * 2
        assert chains * (1 + (config.num_warmup + config.num_samples) * config.worst_step) <= opts["budget"]


def test_chain_layout_and_components_on_a_mixture():
    """TwoRootToy: chains grouped by component; particle k·S + s is draw s of
    chain k; each component's chains sample its own posterior, N((4o + c)/5, 0.2 I)."""
    toy = TwoRootToy()
    o = np.array([0.5, 0.0])
    S = 300
    s = base.make("mala", toy, num_chains=2, num_warmup=100, num_samples=S, step_size=0.1)
    r = s.run(jax.random.PRNGKey(0), toy_observation(o))
    comps = np.asarray(r.components).reshape(4, S)
    np.testing.assert_array_equal(comps, np.repeat([[0], [0], [1], [1]], S, axis=1))
    x = np.asarray(r.particles, np.float64).reshape(4, S, 2)
    # the per-chain draws are the chains' logdensities' positions: the last draw's log-density is info's last row
    ld = np.asarray(r.info.logdensity)[-1]
    ref = [float(base.logdensity(toy.component(a), jnp.asarray(x[k, -1], jnp.float32), toy_observation(o)))
           for k, a in enumerate((0, 0, 1, 1))]
    np.testing.assert_allclose(ld, ref, rtol=1e-4, atol=1e-4)
    for a, centre in ((0, [-2.0, 0.0]), (1, [2.0, 0.0])):
        chains = x[2 * a:2 * a + 2]
        ess, _ = ess_and_rhat(chains)
        want = (4 * o + np.asarray(centre)) / 5
        assert np.all(np.abs(chains.reshape(-1, 2).mean(0) - want) < 4 * np.sqrt(0.2 / ess)), (a, ess)
    one = base.make("mala", toy, num_chains=2, num_warmup=1, num_samples=3, activity=1)
    state = one.init(jax.random.PRNGKey(0), toy_observation(o))
    np.testing.assert_array_equal(np.asarray(state.components), 1)
    assert state.position.shape == (2, 2) and np.asarray(state.evaluations).tolist() == [1, 1]


# ---------------------------------------------------------------- on the H-GPLVM


@pytest.mark.parametrize("kind", ["nuts", "mala"])
def test_run_frames_on_the_hgplvm_at_a_tiny_budget(model, walk35, kind):
    opts = base.budget_options(kind, model, particles=20, layers=10)  # 200 evaluations a frame
    s = base.make(kind, model, **opts)
    truths = [model.markers(jnp.asarray(walk35.poses[i])) for i in (10, 40)]
    obs = jax.tree.map(lambda *x: jnp.stack(x), *[observe(t) for t in truths])
    r = s.run_frames(jax.random.PRNGKey(0), obs)
    K = opts["num_chains"] * model.num_components
    N = K * opts["num_samples"]
    assert r.weights.shape == (2, N) and r.poses.shape[:2] == (2, N) and r.components.shape == (2, N)
    assert np.all(np.isfinite(np.asarray(r.poses))) and np.all(np.isfinite(np.asarray(r.expected_pose)))
    np.testing.assert_allclose(np.asarray(r.weights).sum(1), 1.0, rtol=1e-5)
    evals = np.asarray(r.logdensity_evaluations)
    assert evals.shape == (2,) and np.all(evals <= opts["budget"]) and np.all(evals > K)
    for leaf in jax.tree.leaves(r.particles):
        assert leaf.shape[:2] == (2, N) and np.all(np.isfinite(np.asarray(leaf)))
    np.testing.assert_array_equal(np.asarray(r.components[0]),
                                  np.repeat(np.arange(model.num_components), opts["num_chains"] * opts["num_samples"]))


def test_run_frames_is_run_per_frame(gaussian):
    """One vmap over frames × chains gives each frame what ``run`` gives it
    (float32 rounding differs between batched and unbatched code: close, not equal)."""
    _, _, s, _ = gaussian
    obs = jax.tree.map(lambda *x: jnp.stack(x), toy_observation(POINT), toy_observation([-1.0, 2.0]))
    keys = jax.random.split(jax.random.PRNGKey(5), 2)
    out = s.run_frames(keys, obs)
    assert out.particles.shape == (2, CHAINS * SAMPLES, 2) and out.info.active.shape == (2, WARMUP + SAMPLES, CHAINS)
    for i, point in enumerate((POINT, [-1.0, 2.0])):
        one = s.run(keys[i], toy_observation(point))
        np.testing.assert_allclose(np.asarray(out.particles[i]), np.asarray(one.particles), atol=1e-3)
        assert int(out.logdensity_evaluations[i]) == int(one.logdensity_evaluations)
    again = s.run_frames(jax.random.PRNGKey(5), obs)  # one key: split into one per frame
    np.testing.assert_array_equal(np.asarray(again.particles), np.asarray(out.particles))
