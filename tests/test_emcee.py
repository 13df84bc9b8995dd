"""emcee on the full latent trace: toy posteriors against closed forms, the
bimodal toy (what an ensemble can and cannot do), seeding, the shared
log-density, guard rails, and one real frame of 35_01."""

import emcee
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from toy_models import ToyModel, TwoRootToy, toy_observation

from hgp_ppl.metrics import marker_error_mm
from hgp_ppl.observation import Orthographic2D, observe
from samplers import base
from samplers import emcee as se

BURN = 100


class RightHalfToy(ToyModel):
    """A toy whose only training latents lie at x > 0."""

    def __init__(self, **kw):
        super().__init__(**kw)
        self._grid = self._grid[self._grid[:, 0] > 0]


class ShiftToy(ToyModel):
    """The Gaussian toy with an extra particle parameter, a shift of the first
    coordinate (flat under the prior): x0 keeps its prior N(0, 4), shift ~ N(o0, 4.25)."""

    def particle_parameters(self, observation):
        return {"shift": (observation.points[0, 0], 3.0)}

    def log_likelihood(self, marker_positions, observation, trace=None):
        shift = 0.0 if trace is None or "shift" not in trace else trace["shift"]
        x = marker_positions[0].at[0].add(shift)
        return -0.5 * jnp.sum((x - observation.points[0]) ** 2) / self.lik_var


def post_burn(result):
    return np.asarray(result.info.chain["root"])[BURN:]  # (S, W, 2)


def test_recovers_the_gaussian_posterior_within_monte_carlo_error():
    toy = ToyModel(prior_var=4.0, lik_var=0.25)
    point = np.array([1.3, -0.7])
    r = se.make(toy, num_walkers=32, num_steps=500, init_scale=0.1).run(jax.random.PRNGKey(0),
                                                                       toy_observation(point))
    chain = post_burn(r)
    tau = emcee.autocorr.integrated_time(chain, quiet=True)  # per coordinate, in steps
    n_eff = chain.shape[0] * chain.shape[1] / tau.max()
    assert n_eff > 300
    mean, cov = toy.posterior_moments(point)
    flat = chain.reshape(-1, 2)
    se_mean = np.sqrt(np.diag(cov) / n_eff)
    assert np.all(np.abs(flat.mean(0) - mean) < 4 * se_mean), (flat.mean(0), mean, se_mean)
    est = np.cov(flat.T)
    # SE of a sample covariance entry: sqrt((Σ_ii Σ_jj + Σ_ij²) / n)
    se_cov = np.sqrt((np.outer(np.diag(cov), np.diag(cov)) + cov**2) / n_eff)
    assert np.all(np.abs(est - cov) < 4 * se_cov), (est, cov, se_cov)
    # final walkers are the particles, equally weighted
    assert r.particles["root"].shape == (32, 2) and r.poses.shape == (32, 2)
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
    r = se.make(toy, num_walkers=32, num_steps=300, init_scale=0.1).run(jax.random.PRNGKey(0), obs)
    right = post_burn(r)[..., 0] > 0  # (S, W)
    assert not (right.any(0) & ~right.all(0)).any()  # no walker changes mode after burn-in
    assert 0 < right[-1].mean() < 1  # both modes hold walkers (the grid start covers both)
    near = np.min(np.linalg.norm(np.asarray(r.poses)[:, None] - np.array(modes), axis=-1), 1)
    assert near.max() < 1.0

    # Started on the right half only, the left mode ends with (almost) no walkers
    # (0 or 1 of 32 over eight seeds), far from its posterior mass of 1/2.
    one_sided = RightHalfToy(lik_var=0.05, modes=modes)
    r = se.make(one_sided, num_walkers=32, num_steps=200, init_scale=0.1).run(jax.random.PRNGKey(0), obs)
    left = np.asarray(r.info.chain["root"])[50:, :, 0] < 0
    assert not (left.any(0) & ~left.all(0)).any()
    assert left[-1].mean() < 0.1


def test_bimodal_mode_hopping_de_moves_balance_the_modes():
    """Mixing in differential-evolution moves with γ = 1 (the difference of two
    walkers in different modes carries a walker from one mode to the other)
    lets walkers cross, and the time-averaged mass per mode goes to 1/2."""
    toy = ToyModel(lik_var=0.05, modes=[[-2.0, 0.0], [2.0, 0.0]])
    moves = [(emcee.moves.DEMove(), 0.8), (emcee.moves.DEMove(gamma0=1.0), 0.2)]
    r = se.make(toy, num_walkers=32, num_steps=400, init_scale=0.1, moves=moves).run(
        jax.random.PRNGKey(1), toy_observation([0.0, 0.0]))
    right = (post_burn(r)[..., 0] > 0).astype(float)  # (S, W)
    assert (right.any(0) & ~right.all(0)).all()  # every walker visits both modes
    tau = emcee.autocorr.integrated_time(right[..., None], quiet=True)[0]
    n_eff = right.size / tau
    assert abs(right.mean() - 0.5) < 4 * 0.5 / np.sqrt(n_eff), (right.mean(), n_eff)


def test_extra_parameters_join_the_walkers():
    toy = ShiftToy()
    point = np.array([1.3, -0.7])
    obs = toy_observation(point)
    r = se.make(toy, num_walkers=32, num_steps=500, init_scale=0.1).run(jax.random.PRNGKey(0), obs)
    assert r.particles["shift"].shape == (32,) and r.info.chain["shift"].shape == (500, 32)
    chain = np.concatenate([post_burn(r), np.asarray(r.info.chain["shift"])[BURN:, :, None]], -1)
    n_eff = chain.shape[0] * chain.shape[1] / emcee.autocorr.integrated_time(chain, quiet=True).max()
    for v, mean, var in ((chain[..., 0], 0.0, 4.0), (chain[..., 2], point[0], 4.25)):
        assert abs(v.mean() - mean) < 4 * np.sqrt(var / n_eff), (v.mean(), mean, n_eff)
        assert abs(v.var() - var) < 4 * var * np.sqrt(2 / n_eff), (v.var(), var, n_eff)
    t = {"root": jnp.asarray([0.3, -0.2]), "shift": jnp.asarray(0.9), "activity": jnp.asarray(0)}
    v = np.asarray(se.flatten(t, toy, obs))
    assert v.shape == (3,)
    np.testing.assert_allclose(se.log_prob_fn(toy, obs, 0)(v[None])[0], float(toy.logdensity(t, obs)), rtol=1e-6)
    with pytest.raises(ValueError, match="extra parameters"):
        se.make(toy, num_walkers=5, num_steps=1).run(jax.random.PRNGKey(0), obs)  # 5 < 2·(2 + 1)


def test_same_key_same_result_different_key_different():
    toy = ToyModel()
    obs = toy_observation([0.5, 0.5])
    s = se.make(toy, num_walkers=8, num_steps=20)
    a, b = s.run(jax.random.PRNGKey(3), obs), s.run(jax.random.PRNGKey(3), obs)
    np.testing.assert_array_equal(a.particles["root"], b.particles["root"])
    np.testing.assert_array_equal(a.info.chain["root"], b.info.chain["root"])
    c = s.run(jax.random.PRNGKey(4), obs)
    assert not np.allclose(a.particles["root"], c.particles["root"])
    d = se.make(toy, num_walkers=8, num_steps=20, seed=1).run(jax.random.PRNGKey(3), obs)
    assert not np.allclose(a.particles["root"], d.particles["root"])


def test_evaluations_are_counted_by_calls():
    """Every row the log-density sees is one evaluation: the initial ensemble plus
    one proposal per walker per step."""
    calls = []

    class Counting(ToyModel):
        def logdensity(self, trace, observation):
            jax.debug.callback(lambda x: calls.append(1), trace["root"][0])  # per row under vmap
            return super().logdensity(trace, observation)

    s = se.make(Counting(), num_walkers=10, num_steps=7)
    r = s.run(jax.random.PRNGKey(0), toy_observation([0.0, 1.0]))
    jax.effects_barrier()
    assert int(r.logdensity_evaluations) == 10 * (7 + 1)
    # the jitted log-density runs on blocks of ceil(10/2) = 5 rows, with no padding here
    assert len(calls) == 10 * (7 + 1)


def test_one_ensemble_per_activity_pooled():
    toy = TwoRootToy()
    s = se.make(toy, num_walkers=5, num_steps=5)  # walkers per ensemble
    r = s.run(jax.random.PRNGKey(0), toy_observation([0.0, 0.0]))
    act = np.asarray(r.particles["activity"])
    assert act.tolist() == [0] * 5 + [1] * 5
    np.testing.assert_allclose(np.asarray(r.weights), 1 / 10)
    assert int(r.logdensity_evaluations) == 2 * 5 * (5 + 1)
    # walkers start at their own activity's training latents
    st = s.init(jax.random.PRNGKey(0), toy_observation([0.0, 0.0]))
    grid = np.asarray(toy._grid)
    nearest = np.argmin(np.linalg.norm(st.coords[:, None] - grid[None], axis=-1), 1)
    assert np.all((nearest >= 40) == (act == 1))
    only = se.make(toy, num_walkers=6, num_steps=2, activity=1).run(jax.random.PRNGKey(0),
                                                                   toy_observation([0.0, 0.0]))
    assert np.all(np.asarray(only.particles["activity"]) == 1)


def test_init_and_step_give_the_protocol():
    toy = ToyModel()
    s = se.make(toy, num_walkers=8, num_steps=3)
    obs = toy_observation([1.0, 0.0])
    state = s.init(jax.random.PRNGKey(0), obs)
    assert state.coords.shape == (8, 2) and state.evaluations == 8
    new, info = s.step(jax.random.PRNGKey(1), state)
    assert new.evaluations == 16 and info.accepted.shape == (8,)
    np.testing.assert_allclose(info.mean_logdensity, new.log_prob.mean())
    assert s.name == "emcee" and base.make("emcee", toy, num_walkers=8, num_steps=1).name == "emcee"


def test_run_frames_stacks_frames_with_keys_split_from_one():
    toy = ToyModel()
    s = se.make(toy, num_walkers=6, num_steps=4)
    obs = jax.tree.map(lambda *x: jnp.stack(x), toy_observation([0, 0]), toy_observation([1, 1]))
    key = jax.random.PRNGKey(5)
    out = s.run_frames(key, obs)
    assert out.particles["root"].shape == (2, 6, 2) and out.info.acceptance.shape == (2, 4)
    keys = jax.random.split(key, 2)
    one = s.run(keys[1], toy_observation([1, 1]))
    np.testing.assert_array_equal(out.particles["root"][1], one.particles["root"])
    np.testing.assert_array_equal(s.run_frames(keys, obs).particles["root"], out.particles["root"])


def test_flatten_round_trips(model):
    t = model.training_trace(7)
    v = se.flatten(t, model)
    assert v.shape == (sum(model.latent_dim(n) for n in model.node_names),)
    back = se.unflatten(v, model, t["activity"])
    for n in model.node_names:
        np.testing.assert_array_equal(back[n], t[n])
    assert int(back["activity"]) == int(t["activity"])


def test_guard_rails():
    toy = ToyModel()
    with pytest.raises(ValueError, match="too few walkers"):
        se.make(toy, num_walkers=3)
    with pytest.raises(ValueError, match="too few walkers"):
        se.make(TwoRootToy(), num_walkers=3)  # per ensemble, for a 2-D trace
    with pytest.raises(ValueError, match="non-finite log-densities"):
        se.make(toy, num_walkers=8, num_steps=1).run(jax.random.PRNGKey(0), toy_observation([np.nan, 0.0]))
    with pytest.raises(ValueError, match="out of range"):
        se.make(toy, activity=3)


# ---------------------------------------------------------------- on the H-GPLVM


@pytest.fixture(scope="module")
def frame(model, walk35):
    truth = model.markers(jnp.asarray(walk35.poses[10]))
    return truth, observe(truth)


def test_log_prob_is_the_models_logdensity(model, frame):
    """emcee's log_prob is model.logdensity, batched.  The reference is the jitted
    model.logdensity: off the training points, eager and jitted float32 runs of
    the prior's GP variances differ by ~1e-3 relative (different rounding), more
    than the difference between batched and unbatched compiled runs."""
    _, obs = frame
    traces = [model.training_trace(i) for i in (3, 55)]
    noisy = {k: (v + 0.05 * jax.random.normal(jax.random.PRNGKey(0), v.shape) if k != "activity" else v)
             for k, v in traces[1].items()}
    reference = jax.jit(model.logdensity)
    for t in traces + [noisy]:
        a = int(t["activity"])
        got = se.log_prob_fn(model, obs, a)(np.asarray(se.flatten(t, model))[None])
        assert got.shape == (1,) and got.dtype == np.float64
        np.testing.assert_allclose(got[0], float(reference(t, obs)), rtol=1e-5, atol=1e-4)
    # 2D: the pelvis offset is the last entry of the walker
    ortho = Orthographic2D()
    flat2d = model.with_observation_model(ortho)
    obs2 = observe(ortho.render(frame[0]))
    t = dict(traces[0], pelvis_offset=jnp.asarray(12.0))
    v = np.asarray(se.flatten(t, flat2d, obs2))
    assert v.shape == (19,) and v[-1] == 12.0
    got = se.log_prob_fn(flat2d, obs2, int(t["activity"]))(v[None])[0]
    np.testing.assert_allclose(got, float(jax.jit(flat2d.logdensity)(t, obs2)), rtol=1e-5, atol=1e-3)


def test_one_real_frame_at_about_a_thousand_evaluations(model, frame):
    truth, obs = frame
    dim = sum(model.latent_dim(n) for n in model.node_names)  # 18
    s = se.make(model, num_walkers=2 * dim, num_steps=13)  # two ensembles (activities) of 2·D walkers
    r = s.run(jax.random.PRNGKey(0), obs)
    assert int(r.logdensity_evaluations) == 4 * dim * 14 == 1008
    assert set(np.unique(np.asarray(r.particles["activity"]))) == {0, 1}
    errs = np.asarray(marker_error_mm(jax.vmap(model.markers)(r.poses), truth[None]))
    expected = float(marker_error_mm(model.markers(r.expected_pose), truth))
    assert errs.shape == (4 * dim,) and np.all(np.isfinite(errs)) and np.isfinite(expected)
    assert errs.min() < 150.0
    lp = np.asarray(r.info.mean_logdensity)
    assert lp.shape == (13,) and lp[-1] > lp[0]  # the ensemble climbs from the training latents
