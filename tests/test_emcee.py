"""emcee on a target: toy posteriors against closed forms, the bimodal toy
(what an ensemble can and cannot do), prior-draw starts, seeding, the shared
log-density, guard rails, and one real frame of 35_01."""

import emcee
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from toy_models import ShiftToy, ToyModel, TwoRootToy, toy_observation

from hgp_ppl.metrics import marker_error_mm
from hgp_ppl.observation import Orthographic2D, observe
from samplers import base
from samplers import emcee as se

BURN = 100


def post_burn(result):
    return np.asarray(result.info.chain)[BURN:]  # (S, W, 2): a toy's position is a bare 2-vector


def n_eff(chain):
    """Draws over the integrated autocorrelation time (the worst coordinate)."""
    return chain.shape[0] * chain.shape[1] / emcee.autocorr.integrated_time(chain, quiet=True).max()


def test_recovers_the_gaussian_posterior_within_monte_carlo_error():
    toy = ToyModel(prior_var=4.0, lik_var=0.25)
    point = np.array([1.3, -0.7])
    r = se.make(toy, num_walkers=32, num_steps=500).run(jax.random.PRNGKey(0), toy_observation(point))
    chain = post_burn(r)
    n = n_eff(chain)
    assert n > 300
    mean, cov = toy.posterior_moments(point)
    flat = chain.reshape(-1, 2)
    se_mean = np.sqrt(np.diag(cov) / n)
    assert np.all(np.abs(flat.mean(0) - mean) < 4 * se_mean), (flat.mean(0), mean, se_mean)
    est = np.cov(flat.T)
    # SE of a sample covariance entry: sqrt((Σ_ii Σ_jj + Σ_ij²) / n)
    se_cov = np.sqrt((np.outer(np.diag(cov), np.diag(cov)) + cov**2) / n)
    assert np.all(np.abs(est - cov) < 4 * se_cov), (est, cov, se_cov)
    # final walkers are the particles, equally weighted, all of the one component
    assert r.particles.shape == (32, 2) and r.poses.shape == (32, 2)
    np.testing.assert_array_equal(np.asarray(r.particles), np.asarray(r.info.chain)[-1])
    np.testing.assert_array_equal(np.asarray(r.components), 0)
    np.testing.assert_allclose(np.asarray(r.weights), 1 / 32)
    np.testing.assert_allclose(np.asarray(r.expected_pose), np.asarray(r.poses).mean(0), rtol=1e-5)
    assert 0.3 < float(np.mean(r.info.acceptance)) < 0.95


def test_bimodal_stretch_moves_keep_the_split_they_start_with():
    """The stretch move proposes c + z (s − c) for walker s and another walker c,
    z in [1/2, 2]: the segment from the midpoint of s and c to the far side of s.
    With s in one mode and c in the other it never reaches c's mode, so once the
    walkers have settled into the modes (here after a few dozen steps) none
    crosses: the split between the modes is whatever burn-in left, not the
    posterior's 1/2.  (During burn-in, two walkers on the same side can still
    throw one across.)"""
    modes = [[-2.0, 0.0], [2.0, 0.0]]
    toy = ToyModel(lik_var=0.05, modes=modes)
    obs = toy_observation([0.0, 0.0])
    r = se.make(toy, num_walkers=32, num_steps=300).run(jax.random.PRNGKey(0), obs)
    right = post_burn(r)[..., 0] > 0  # (S, W)
    assert not (right.any(0) & ~right.all(0)).any()  # no walker changes mode after burn-in
    assert 0 < right[-1].mean() < 1  # both modes hold walkers (the prior draws cover both)
    near = np.min(np.linalg.norm(np.asarray(r.poses)[:, None] - np.array(modes), axis=-1), 1)
    assert near.max() < 1.0

    # Started on the right half only (the prior draws folded onto x0 > 0), the
    # left mode ends with (almost) no walkers, far from its posterior mass of 1/2.
    s = se.make(toy, num_walkers=32, num_steps=1)
    state = s.init(jax.random.PRNGKey(0), obs)
    coords = state.coords.copy()
    coords[:, 0] = np.abs(coords[:, 0])
    state = state._replace(coords=coords, log_prob=se.log_prob_fn(toy, obs)(coords))
    left = []
    for key in jax.random.split(jax.random.PRNGKey(1), 200):
        state, info = s.step(key, state)
        left.append(np.asarray(info.chain)[:, 0] < 0)
    left = np.asarray(left)[50:]
    assert not (left.any(0) & ~left.all(0)).any()
    assert left[-1].mean() < 0.1


def test_bimodal_mode_hopping_de_moves_balance_the_modes():
    """Mixing in differential-evolution moves with γ = 1 (the difference of two
    walkers in different modes carries a walker from one mode to the other)
    lets walkers cross, and the time-averaged mass per mode goes to 1/2."""
    toy = ToyModel(lik_var=0.05, modes=[[-2.0, 0.0], [2.0, 0.0]])
    moves = [(emcee.moves.DEMove(), 0.8), (emcee.moves.DEMove(gamma0=1.0), 0.2)]
    r = se.make(toy, num_walkers=32, num_steps=400, moves=moves).run(
        jax.random.PRNGKey(1), toy_observation([0.0, 0.0]))
    right = (post_burn(r)[..., 0] > 0).astype(float)  # (S, W)
    assert (right.any(0) & ~right.all(0)).all()  # every walker visits both modes
    tau = emcee.autocorr.integrated_time(right[..., None], quiet=True)[0]
    n = right.size / tau
    assert abs(right.mean() - 0.5) < 4 * 0.5 / np.sqrt(n), (right.mean(), n)


def test_a_dict_position_and_its_free_parameter_join_the_walkers():
    """A position with several entries (the H-GPLVM's nodes and the 2D pelvis
    offset, here the toy's point and its shift) is one flat walker, and the
    chain is that PyTree; the posterior is the closed form over all three."""
    toy = ShiftToy()
    point = np.array([1.3, -0.7])
    obs = toy_observation(point)
    r = se.make(toy, num_walkers=32, num_steps=600).run(jax.random.PRNGKey(0), obs)
    assert r.particles["shift"].shape == (32,) and r.particles["x"].shape == (32, 2)
    assert r.info.chain["shift"].shape == (600, 32) and r.info.chain["x"].shape == (600, 32, 2)
    chain = np.concatenate([np.asarray(r.info.chain["x"])[BURN:],
                            np.asarray(r.info.chain["shift"])[BURN:, :, None]], -1)  # (S, W, 3)
    n = n_eff(chain)
    assert n > 200
    mean, cov = toy.posterior_moments(point)
    flat = chain.reshape(-1, 3)
    var = np.diag(cov)
    assert np.all(np.abs(flat.mean(0) - mean) < 4 * np.sqrt(var / n)), (flat.mean(0), mean)
    assert np.all(np.abs(flat.var(0) - var) < 4 * var * np.sqrt(2 / n)), (flat.var(0), var)
    # the layout flattens and unflattens the dict; log_prob_fn is the target's log-density
    lay = se.layout(toy)
    assert lay.size == 3
    t = {"x": jnp.asarray([0.3, -0.2]), "shift": jnp.asarray(0.9)}
    v = np.asarray(lay.flatten(t))
    assert v.shape == (3,)
    back = lay.unflatten(v)
    np.testing.assert_array_equal(back["x"], t["x"])
    np.testing.assert_array_equal(back["shift"], t["shift"])
    np.testing.assert_allclose(se.log_prob_fn(toy, obs)(v[None])[0], float(base.logdensity(toy, t, obs)),
                               rtol=1e-6)
    with pytest.raises(ValueError, match="3-D position"):
        se.make(toy, num_walkers=5, num_steps=1)  # 5 < 2·(2 + 1)


def test_same_key_same_result_different_key_different():
    toy = ToyModel()
    obs = toy_observation([0.5, 0.5])
    s = se.make(toy, num_walkers=8, num_steps=20)
    a, b = s.run(jax.random.PRNGKey(3), obs), s.run(jax.random.PRNGKey(3), obs)
    np.testing.assert_array_equal(a.particles, b.particles)
    np.testing.assert_array_equal(a.info.chain, b.info.chain)
    c = s.run(jax.random.PRNGKey(4), obs)
    assert not np.allclose(a.particles, c.particles)
    d = se.make(toy, num_walkers=8, num_steps=20, seed=1).run(jax.random.PRNGKey(3), obs)
    assert not np.allclose(a.particles, d.particles)


def test_evaluations_are_counted_by_calls():
    """Every row the log-density sees is one evaluation: the initial ensemble plus
    one proposal per walker per step."""
    calls = []

    class Counting(ToyModel):
        def log_likelihood(self, x, observation):
            jax.debug.callback(lambda v: calls.append(1), x[0])  # per row under vmap
            return super().log_likelihood(x, observation)

    s = se.make(Counting(), num_walkers=10, num_steps=7)
    r = s.run(jax.random.PRNGKey(0), toy_observation([0.0, 1.0]))
    jax.effects_barrier()
    assert int(r.logdensity_evaluations) == 10 * (7 + 1)
    # the jitted log-density runs on blocks of ceil(10/2) = 5 rows, with no padding here
    assert len(calls) == 10 * (7 + 1)


def test_one_ensemble_per_component_pooled():
    toy = TwoRootToy()
    obs = toy_observation([0.0, 0.0])
    s = se.make(toy, num_walkers=5, num_steps=5)  # walkers per ensemble
    r = s.run(jax.random.PRNGKey(0), obs)
    assert np.asarray(r.components).tolist() == [0] * 5 + [1] * 5
    np.testing.assert_allclose(np.asarray(r.weights), 1 / 10)
    assert int(r.logdensity_evaluations) == 2 * 5 * (5 + 1)
    only = se.make(toy, num_walkers=6, num_steps=2, activity=1).run(jax.random.PRNGKey(0), obs)
    assert np.all(np.asarray(only.components) == 1) and only.particles.shape == (6, 2)


def test_walkers_start_at_draws_from_their_components_prior():
    """Each ensemble's initial walkers are draws from its component's prior
    (TwoRootToy: N((∓2, 0), I)): their mean and variance match it within 4
    standard errors, and their log-densities are the component's."""
    toy = TwoRootToy()
    obs = toy_observation([0.5, 0.0])
    n = 400
    state = se.make(toy, num_walkers=n, num_steps=1).init(jax.random.PRNGKey(0), obs)
    assert state.coords.shape == (2 * n, 2) and state.evaluations == 2 * n
    for a, centre in ((0, [-2.0, 0.0]), (1, [2.0, 0.0])):
        x = state.coords[state.components == a]
        assert x.shape == (n, 2)
        assert np.all(np.abs(x.mean(0) - centre) < 4 * np.sqrt(1.0 / n)), (a, x.mean(0))
        assert np.all(np.abs(x.var(0) - 1.0) < 4 * np.sqrt(2.0 / n)), (a, x.var(0))
        ref = jax.vmap(lambda p, a=a: base.logdensity(toy.component(a), p, obs))(jnp.asarray(x, jnp.float32))
        np.testing.assert_allclose(state.log_prob[state.components == a], np.asarray(ref), rtol=1e-5, atol=1e-5)
    # no two walkers alike, and another key gives other draws
    assert len(np.unique(state.coords[:, 0])) == 2 * n
    other = se.make(toy, num_walkers=n, num_steps=1).init(jax.random.PRNGKey(1), obs)
    assert not np.allclose(other.coords, state.coords)


def test_init_and_step_give_the_protocol():
    toy = ToyModel()
    s = se.make(toy, num_walkers=8, num_steps=3)
    obs = toy_observation([1.0, 0.0])
    state = s.init(jax.random.PRNGKey(0), obs)
    assert state.coords.shape == (8, 2) and state.evaluations == 8
    new, info = s.step(jax.random.PRNGKey(1), state)
    assert new.evaluations == 16 and info.accepted.shape == (8,) and info.chain.shape == (8, 2)
    np.testing.assert_allclose(info.chain, new.coords.astype(np.float32))
    np.testing.assert_allclose(info.mean_logdensity, new.log_prob.mean())
    assert s.name == "emcee" and base.make("emcee", toy, num_walkers=8, num_steps=1).name == "emcee"


def test_run_frames_stacks_frames_with_keys_split_from_one():
    toy = ToyModel()
    s = se.make(toy, num_walkers=6, num_steps=4)
    obs = jax.tree.map(lambda *x: jnp.stack(x), toy_observation([0, 0]), toy_observation([1, 1]))
    key = jax.random.PRNGKey(5)
    out = s.run_frames(key, obs)
    assert out.particles.shape == (2, 6, 2) and out.info.acceptance.shape == (2, 4)
    assert out.components.shape == (2, 6)
    keys = jax.random.split(key, 2)
    one = s.run(keys[1], toy_observation([1, 1]))
    np.testing.assert_array_equal(out.particles[1], one.particles)
    np.testing.assert_array_equal(s.run_frames(keys, obs).particles, out.particles)


def test_layout_round_trips(model):
    position, _ = model.training_position(7)
    lay = se.layout(model)
    v = lay.flatten(position)
    assert v.shape == (sum(model.latent_dim(n) for n in model.nodes),) == (lay.size,)
    back = lay.unflatten(v)
    assert set(back) == set(model.nodes)
    for n in model.nodes:
        np.testing.assert_array_equal(back[n], position[n])
    # leading axes pass through
    batch = jax.tree.map(lambda x: jnp.stack([x, x + 1.0, x - 1.0]), position)
    vb = lay.flatten(batch)
    assert vb.shape == (3, lay.size)
    np.testing.assert_array_equal(vb[1], v + 1.0)
    np.testing.assert_array_equal(lay.unflatten(vb)[model.root][2], position[model.root] - 1.0)
    # a 2D model's position carries the pelvis offset: one more entry
    lay2 = se.layout(model.with_observation_model(Orthographic2D()))
    assert lay2.size == lay.size + 1
    p2 = dict(position, pelvis_offset=jnp.asarray(12.0))
    assert float(lay2.unflatten(lay2.flatten(p2))["pelvis_offset"]) == 12.0


def test_guard_rails():
    toy = ToyModel()
    with pytest.raises(ValueError, match="too few walkers"):
        se.make(toy, num_walkers=3)
    with pytest.raises(ValueError, match="too few walkers"):
        se.make(TwoRootToy(), num_walkers=3)  # per ensemble, for a 2-D position
    with pytest.raises(ValueError, match="non-finite log-densities"):
        se.make(toy, num_walkers=8, num_steps=1).run(jax.random.PRNGKey(0), toy_observation([np.nan, 0.0]))
    with pytest.raises(ValueError, match="out of range"):
        se.make(toy, activity=3)
    with pytest.raises(ValueError, match="out of range"):
        se.make(TwoRootToy(), activity=2)
    with pytest.raises(ValueError, match="num_steps"):
        se.make(toy, num_steps=0)


# ---------------------------------------------------------------- on the H-GPLVM


@pytest.fixture(scope="module")
def frame(model, walk35):
    truth = model.markers(jnp.asarray(walk35.poses[10]))
    return truth, observe(truth)


def test_log_prob_is_the_models_logdensity(model, frame):
    """emcee's log_prob on a component is that component's log-density
    (``log_prior_given + log_likelihood``), batched; on the model itself, the
    mixture's ``model.logdensity``.  The reference is jitted with the model as
    an argument, as the samplers compile it: the float32 GP variances of the
    prior round differently when the model is closed over (XLA folds its arrays
    as constants) or run eagerly, by up to ~1e-3 absolute here, more than the
    difference between batched and unbatched compiled runs (~1e-5)."""
    _, obs = frame
    lay = se.layout(model)
    (p3, a3), (p55, a55) = model.training_position(3), model.training_position(55)
    assert {a3, a55} == {0, 1}
    noisy = {k: v + 0.05 * jax.random.normal(jax.random.PRNGKey(0), v.shape) for k, v in p55.items()}
    given = jax.jit(lambda m, p, a: m.log_prior_given(p, a) + m.log_likelihood(p, obs))
    mixture = jax.jit(lambda m, p: m.logdensity(p, obs))
    for p, a in ((p3, a3), (p55, a55), (noisy, a55)):
        v = np.asarray(lay.flatten(p))[None]
        got = se.log_prob_fn(model.component(a), obs)(v)
        assert got.shape == (1,) and got.dtype == np.float64
        np.testing.assert_allclose(got[0], float(given(model, p, a)), rtol=1e-5, atol=1e-4)
        np.testing.assert_allclose(se.log_prob_fn(model, obs)(v)[0], float(mixture(model, p)), rtol=1e-5, atol=1e-4)
    # 2D: the pelvis offset is one entry of the walker, under its N(0, 50²) prior
    ortho = Orthographic2D()
    flat2d = model.with_observation_model(ortho)
    obs2 = observe(ortho.render(frame[0]))
    lay2 = se.layout(flat2d)
    p = dict(p3, pelvis_offset=jnp.asarray(12.0))
    v = np.asarray(lay2.flatten(p))
    assert v.shape == (19,) and 12.0 in v
    f = se.log_prob_fn(flat2d.component(a3), obs2)
    got = f(v[None])[0]
    ref = jax.jit(lambda m, p: m.log_prior_given(p, a3) + m.log_likelihood(p, obs2))
    np.testing.assert_allclose(got, float(ref(flat2d, p)), rtol=1e-5, atol=1e-4)
    # moving the offset changes the prior by its Gaussian term (the likelihood too)
    p0 = dict(p, pelvis_offset=jnp.asarray(0.0))
    np.testing.assert_allclose(float(flat2d.log_prior_given(p, a3) - flat2d.log_prior_given(p0, a3)),
                               -0.5 * (12.0 / 50.0) ** 2, rtol=1e-3)


def test_one_real_frame_at_about_a_thousand_evaluations(model, frame):
    truth, obs = frame
    dim = se.layout(model).size  # 18
    assert dim == sum(model.latent_dim(n) for n in model.nodes) == 18
    s = se.make(model, num_walkers=2 * dim, num_steps=13)  # two ensembles (activities) of 2·D walkers
    r = s.run(jax.random.PRNGKey(0), obs)
    assert int(r.logdensity_evaluations) == 4 * dim * 14 == 1008
    assert np.asarray(r.components).tolist() == [0] * (2 * dim) + [1] * (2 * dim)
    assert set(r.particles) == set(model.nodes)
    errs = np.asarray(marker_error_mm(jax.vmap(model.markers)(r.poses), truth[None]))
    expected = float(marker_error_mm(model.markers(r.expected_pose), truth))
    assert errs.shape == (4 * dim,) and np.all(np.isfinite(errs)) and np.isfinite(expected)
    assert errs.min() < 150.0
    lp = np.asarray(r.info.mean_logdensity)
    assert lp.shape == (13,) and lp[-1] > lp[0]  # the ensemble climbs from its prior draws
