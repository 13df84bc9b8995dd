"""The annealed particle filter: toy targets, β bisection, resampling,
crossover, the back-off schedule, missing markers, and the shared log-density."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from toy_models import ToyModel, toy_observation

from hgp_ppl.observation import observe
from samplers import apf, base, resampling

# ---------------------------------------------------------------- toys


def test_apf_finds_the_likelihood_peak_of_a_gaussian_toy():
    """The APF anneals towards the mode of w(z, x) (Deutscher & Reid): its
    weighted mean lands on the likelihood peak, well within the prior's spread."""
    toy = ToyModel(prior_var=4.0, lik_var=0.25)
    s = apf.make(toy, num_particles=400, num_layers=8)
    point = np.array([1.3, -0.7])
    r = s.run(jax.random.PRNGKey(0), toy_observation(point))
    mean = np.asarray(jnp.sum(r.weights[:, None] * r.poses, 0))
    np.testing.assert_allclose(mean, point, atol=0.1)
    spread = np.sqrt(np.asarray(jnp.sum(r.weights[:, None] * (r.poses - mean) ** 2, 0)))
    assert np.all(spread < 0.5)  # annealed: narrower than the likelihood (sd 0.5)


def test_apf_lands_on_a_mode_of_a_bimodal_toy():
    toy = ToyModel(lik_var=0.05, modes=[[-2.0, 0.0], [2.0, 0.0]])
    s = apf.make(toy, num_particles=300, num_layers=8)
    hits = []
    for seed in range(4):
        r = s.run(jax.random.PRNGKey(seed), toy_observation([0.0, 0.0]))
        best = np.asarray(r.poses[jnp.argmax(r.weights)])
        hits.append(np.min(np.linalg.norm(best[None] - np.array([[-2, 0], [2, 0]]), axis=1)))
    assert max(hits) < 0.3


def test_beta_bisection_hits_the_survival_rate():
    rng = np.random.default_rng(0)
    for target in (0.2, 0.5, 0.8):
        ll = jnp.asarray(rng.normal(size=200) * 30.0)
        beta = apf.bisect_beta(ll, target)
        lw = beta * ll
        w = jnp.exp(lw - jax.scipy.special.logsumexp(lw))
        assert float(1.0 / jnp.sum(w**2) / 200) == pytest.approx(target, abs=1e-4)
    # equal weights: survival is 1 whatever β
    assert np.isfinite(float(apf.bisect_beta(jnp.zeros(10), 0.5)))


@pytest.mark.parametrize("name", sorted(resampling.SCHEMES))
def test_resampling_is_unbiased(name):
    scheme = resampling.SCHEMES[name]
    w = jnp.asarray([0.05, 0.3, 0.1, 0.25, 0.3])
    f = jnp.asarray([3.0, -1.0, 2.0, 0.5, 4.0])
    keys = jax.random.split(jax.random.PRNGKey(1), 4000)
    means = jax.vmap(lambda k: f[scheme(k, w, 7)].mean())(keys)
    exact = float(jnp.sum(w * f))
    se = float(jnp.std(means)) / np.sqrt(len(keys))
    assert abs(float(means.mean()) - exact) < 4 * se + 1e-6
    idx = scheme(jax.random.PRNGKey(2), w, 7)
    assert idx.shape == (7,) and int(idx.min()) >= 0 and int(idx.max()) < 5


# ---------------------------------------------------------------- on the H-GPLVM


@pytest.fixture(scope="module")
def frames(model, walk35):
    gt = jax.vmap(model.markers)(jnp.asarray(walk35.poses[::15]))
    return gt, jax.vmap(observe)(gt)


@pytest.fixture(scope="module")
def small_apf(model):
    return apf.make(model, num_particles=40, num_layers=5)


def test_schedule_visits_the_levels_it_claims(model, small_apf, frames):
    _, obs = frames
    r = small_apf.run(jax.random.PRNGKey(0), jax.tree.map(lambda x: x[0], obs))
    names = model.node_names
    f = np.asarray(r.info.frontier)
    searched = [{names[i] for i in np.flatnonzero(row)} for row in f]
    assert searched[0] == {"root"}
    assert searched[1] == {"lower_body", "abdomen", "upper_body"}
    for row in searched[2:]:
        assert row == set(model.leaves)
    np.testing.assert_allclose(np.asarray(r.info.survival), 0.5, atol=2e-3)
    assert int(r.logdensity_evaluations) == 40 * 5
    np.testing.assert_allclose(float(r.weights.sum()), 1.0, rtol=1e-5)


def test_back_off_stops_above_a_subtree_with_missing_markers(model, small_apf, frames):
    _, obs = frames
    one = jax.tree.map(lambda x: x[0], obs)
    mask = np.ones(15)
    mask[[model.marker_names.index(m) for m in ("rshoulder", "relbow", "rwrist")]] = 0
    r = small_apf.run(jax.random.PRNGKey(0), one._replace(mask=jnp.asarray(mask)))
    names = model.node_names
    last = {names[i] for i in np.flatnonzero(np.asarray(r.info.frontier[-1]))}
    assert last == {"left_leg", "right_leg", "abdomen", "upper_body"}
    flat = apf.make(model, num_particles=40, num_layers=5, respect_missing=False)
    r = flat.run(jax.random.PRNGKey(0), one._replace(mask=jnp.asarray(mask)))
    last = {names[i] for i in np.flatnonzero(np.asarray(r.info.frontier[-1]))}
    assert last == set(model.leaves)


def test_crossover_permutes_each_new_node_and_keeps_n(model, frames):
    _, obs = frames
    one = jax.tree.map(lambda x: x[0], obs)
    with_x = apf.make(model, num_particles=30, num_layers=3)
    without = apf.make(model, num_particles=30, num_layers=3, crossover=False)
    state = with_x.init(jax.random.PRNGKey(3), one)
    a, _ = with_x.step(jax.random.PRNGKey(4), state)
    b, _ = without.step(jax.random.PRNGKey(4), state)
    for n in ("lower_body", "abdomen", "upper_body"):  # newly searched after layer 0
        xa, xb = np.asarray(a.particles[n]), np.asarray(b.particles[n])
        assert xa.shape == (30, 2)
        np.testing.assert_allclose(np.sort(xa, axis=0), np.sort(xb, axis=0), rtol=1e-5, atol=1e-7)
        assert not np.allclose(xa, xb)  # but not in the same order
    # Activities (and the root) are not permuted.
    np.testing.assert_array_equal(a.components, b.components)
    np.testing.assert_array_equal(a.particles["root"], b.particles["root"])


def test_random_permutation_is_a_uniform_permutation():
    """Every n gives a permutation of range(n); over many keys each value lands
    in each position equally often (a chi-square test at n = 5, 4000 draws:
    the 1e-4 quantile of chi-square with 16 degrees of freedom is about 46)."""
    for n in (1, 2, 5, 100, 129):
        p = np.asarray(apf.random_permutation(jax.random.PRNGKey(n), n))
        np.testing.assert_array_equal(np.sort(p), np.arange(n))
    draws = jax.vmap(lambda k: apf.random_permutation(k, 5))(jax.random.split(jax.random.PRNGKey(0), 4000))
    counts = np.zeros((5, 5))
    np.add.at(counts, (np.tile(np.arange(5), 4000), np.asarray(draws).ravel()), 1)
    expected = 4000 / 5
    assert np.sum((counts - expected) ** 2 / expected) < 46


def test_same_seed_same_result(small_apf, frames):
    _, obs = frames
    one = jax.tree.map(lambda x: x[1], obs)
    r1 = small_apf.run(jax.random.PRNGKey(7), one)
    r2 = small_apf.run(jax.random.PRNGKey(7), one)
    r3 = small_apf.run(jax.random.PRNGKey(8), one)
    np.testing.assert_array_equal(r1.poses, r2.poses)
    assert not np.array_equal(np.asarray(r1.poses), np.asarray(r3.poses))


def test_apf_weights_come_from_the_shared_logdensity(model, small_apf, frames):
    """Final weights ∝ exp(β_R · (logdensity − log_prior)) of the returned particles."""
    _, obs = frames
    one = jax.tree.map(lambda x: x[2], obs)
    r = small_apf.run(jax.random.PRNGKey(5), one)
    lik = jax.vmap(lambda t: model.logdensity(t, one) - model.log_prior(t))(r.particles)
    lw = r.info.beta[-1] * lik
    w = jnp.exp(lw - jax.scipy.special.logsumexp(lw))
    np.testing.assert_allclose(np.asarray(w), np.asarray(r.weights), atol=2e-3)


def test_frames_run_batched_and_reproducibly(small_apf, frames):
    gt, obs = frames
    n = gt.shape[0]
    keys = jax.random.split(jax.random.PRNGKey(9), n)
    batch = small_apf.run_frames(keys, obs)
    again = small_apf.run_frames(keys, obs)
    assert batch.poses.shape == (n, 40, 50) and batch.weights.shape == (n, 40)
    assert batch.info.beta.shape == (n, 5)
    np.testing.assert_array_equal(batch.poses, again.poses)
    # Frames are independent searches: different frames, different answers.
    assert not np.allclose(batch.expected_pose[0], batch.expected_pose[1])


def test_registry_finds_builtins_and_plugins(model):
    assert {"apf", "emcee", "smc"} <= set(base.available())
    assert base.get("apf") is apf.make
    calls = []
    base.register("mine", lambda m, **kw: calls.append(kw) or "built")
    try:
        assert base.make("mine", model, x=1) == "built" and calls == [{"x": 1}]
    finally:
        base.unregister("mine")  # leave the registry as it was
    assert "mine" not in base.available()
    with pytest.raises(KeyError, match="unknown sampler"):
        base.get("nope")


def test_a_sampler_without_budget_options_refuses_a_budget(model):
    base.register("plain", lambda m, **kw: "built")
    try:
        assert base.budget_options("plain", model) == {}
        with pytest.raises(base.BudgetError, match="budget_options"):
            base.budget_options("plain", model, particles=50, layers=4)
    finally:
        base.unregister("plain")
    assert base.budget_options("apf", model, particles=50, layers=4) == {"num_particles": 50, "num_layers": 4}


def test_apf_runs_on_a_plain_target_through_a_flat_hierarchy():
    """A target with no tree: one node, the whole position; the APF still anneals."""
    toy = ToyModel(prior_var=4.0, lik_var=0.25)
    h = base.flat_hierarchy(toy)
    assert isinstance(h, base.Hierarchy) and not isinstance(toy, base.Hierarchy)
    assert isinstance(toy, base.Target)
    r = apf.make(toy, num_particles=200, num_layers=6).run(jax.random.PRNGKey(1), toy_observation([0.5, 0.5]))
    assert r.particles.shape == (200, 2) and np.all(np.asarray(r.components) == 0)
    np.testing.assert_array_equal(np.asarray(r.info.frontier), True)
