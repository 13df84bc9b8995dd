"""The refinement stage (hgp_ppl/refine.py): latent, pose and pose-apf after an
APF search, its counting, its options and its place in estimate()."""

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from toy_models import ToyModel

from hgp_ppl import refine as R
from hgp_ppl.errors import DataError
from hgp_ppl.estimate import estimate
from hgp_ppl.metrics import marker_error_mm
from hgp_ppl.observation import Markers3D, observe
from samplers import apf

N, LAYERS = 30, 4
CONFIGS = {
    "latent": R.RefineConfig("latent", num_best=4, steps=12, learning_rate=0.05),
    # the pose optimisation alone, from the particle: what "never worse than its start" is about
    "pose": R.RefineConfig("pose", num_best=4, steps=12, learning_rate=0.05, latent_first=False),
    "pose-apf": R.RefineConfig("pose-apf", layers=3),
}


@pytest.fixture(scope="module")
def frames(model, walk35):
    """Two real frames of the walk, as noise-free 3D markers."""
    truth = np.asarray(model.markers_batch(jnp.asarray(walk35.poses[[10, 55]])))
    return truth, jax.vmap(observe)(jnp.asarray(truth))


@pytest.fixture(scope="module")
def search(model, frames):
    return apf.make(model, num_particles=N, num_layers=LAYERS).run_frames(jax.random.PRNGKey(0), frames[1])


@pytest.fixture(scope="module")
def refined(model, frames, search):
    """Each method's refinement of the search, compiled once per method."""
    return {m: R.refine_frames(model, search, frames[1], jax.random.PRNGKey(1), c) for m, c in CONFIGS.items()}


def _error(model, poses, truth):
    return np.asarray(marker_error_mm(np.asarray(model.markers_batch(poses)), truth[:, None]))


@pytest.mark.parametrize("method", ["latent", "pose"])
def test_refinement_never_worsens_the_best_particle_and_reduces_the_error(model, frames, search, refined, method):
    truth, obs = frames
    r, _ = refined[method]
    best = np.asarray(jnp.argmax(search.weights, axis=1))
    for f in range(2):
        one = jax.tree.map(lambda v, f=f: v[f], search.particles)
        top = jax.tree.map(lambda v, f=f: v[best[f]], one)
        leaves = {leaf: top[leaf] for leaf in model.leaves}
        o = jax.tree.map(lambda v, f=f: v[f], obs)
        if method == "latent":
            start = R.latent_logdensity(model, leaves, {}, o)
        else:
            start = R.pose_logdensity(model, model.decode(top), leaves, {}, o, latent_prior=False)
        # The first refined particle is the search's best (top_k), started there.
        # rtol 1e-3: the pose density's GP variances near the training points
        # are differences of nearly equal float32 numbers, and compiled
        # contexts that fuse differently gave values 1.5e-4 to 3e-4 apart.
        np.testing.assert_allclose(float(r.info.start[f, 0]), float(start), rtol=1e-3, atol=1e-3)
        assert np.all(np.asarray(r.info.final[f]) >= np.asarray(r.info.start[f]) - 1e-5)
        assert float(np.max(r.info.final[f])) >= float(start) - 1e-5
    np.testing.assert_allclose(np.asarray(r.weights.sum(1)), 1.0, rtol=1e-5)
    assert r.poses.shape == (2, 4, 50) and r.weights.shape == (2, 4) and r.components.shape == (2, 4)
    np.testing.assert_allclose(np.asarray(r.expected_pose), np.einsum("fn,fnp->fp", r.weights, r.poses),
                               rtol=1e-5, atol=1e-4)
    # With every marker observed, noise-free, the optimistic error falls.
    before = _error(model, search.poses, truth).min(1)
    after = _error(model, r.poses, truth).min(1)
    assert np.mean(after) < np.mean(before)
    if method == "latent":  # the poses are the refined latents' decoding
        np.testing.assert_allclose(np.asarray(r.poses[0]), np.asarray(jax.vmap(model.decode)(
            jax.tree.map(lambda v: v[0], r.particles))), rtol=1e-3, atol=1e-2)


@dataclass(frozen=True)
class CountingMarkers3D(Markers3D):
    """Markers3D that counts, on the host, every likelihood it evaluates."""

    def log_likelihood(self, markers_mm, observation, position=None):
        value = super().log_likelihood(markers_mm, observation, position)
        jax.debug.callback(_count, value)
        return value


jax.tree_util.register_dataclass(CountingMarkers3D, data_fields=["sigma_mm"], meta_fields=["truncate_mm", "dims"])


CALLS = [0]


def _count(value):
    CALLS[0] += int(np.size(value))


@pytest.mark.parametrize("method", ["latent", "pose-apf"])
def test_evaluations_are_counted_as_documented(model, frames, search, method):
    """N + K · (steps + 1) for latent (pose counts alike), N · layers for pose-apf:
    the returned counts, and an independent count of likelihood calls."""
    counting = model.with_observation_model(CountingMarkers3D())
    cfg = R.RefineConfig(method, num_best=3, steps=4, layers=2)
    CALLS[0] = 0
    r, extra = R.refine_frames(counting, search, frames[1], jax.random.PRNGKey(2), cfg)
    jax.block_until_ready(r)
    jax.effects_barrier()
    want = N + 3 * (4 + 1) if method == "latent" else N * 2
    assert cfg.evaluations(N) == want
    np.testing.assert_array_equal(np.asarray(extra), [want, want])
    assert CALLS[0] == 2 * want  # two frames
    np.testing.assert_array_equal(np.asarray(r.logdensity_evaluations),
                                  np.asarray(search.logdensity_evaluations) + want)


def test_pose_apf_keeps_n_particles_with_normalised_weights(model, frames, search, refined):
    truth, _ = frames
    r, extra = refined["pose-apf"]
    assert r.poses.shape == (2, N, 50) and r.weights.shape == (2, N) and r.components.shape == (2, N)
    np.testing.assert_allclose(np.asarray(r.weights.sum(1)), 1.0, rtol=1e-5)
    assert np.all(np.asarray(r.weights) >= 0)
    np.testing.assert_array_equal(np.asarray(extra), [N * 3, N * 3])
    assert r.info.beta.shape == (2, 3)
    np.testing.assert_allclose(np.asarray(r.info.survival), 0.5, atol=0.02)
    np.testing.assert_allclose(np.asarray(r.expected_pose), np.einsum("fn,fnp->fp", r.weights, r.poses),
                               rtol=1e-5, atol=1e-4)
    assert np.all(np.isfinite(_error(model, r.poses, truth)))


def test_same_key_same_refinement(model, frames, search, refined):
    r1, _ = refined["pose-apf"]
    r2, _ = R.refine_frames(model, search, frames[1], jax.random.PRNGKey(1), CONFIGS["pose-apf"])
    r3, _ = R.refine_frames(model, search, frames[1], jax.random.PRNGKey(3), CONFIGS["pose-apf"])
    np.testing.assert_array_equal(np.asarray(r1.poses), np.asarray(r2.poses))
    assert not np.array_equal(np.asarray(r1.poses), np.asarray(r3.poses))
    again, _ = R.refine_frames(model, search, frames[1], jax.random.PRNGKey(9), CONFIGS["latent"])
    np.testing.assert_array_equal(np.asarray(refined["latent"][0].poses), np.asarray(again.poses))  # no randomness


@pytest.mark.parametrize("options, match", [
    ({"method": "bogus"}, "expected one of none, latent, pose, pose-apf"),
    ({"num_best": 0}, "num_best must be an integer >= 1"),
    ({"steps": 2.5}, "steps must be an integer"),
    ({"learning_rate": -0.1}, "learning_rate must be a finite number > 0"),
    ({"layers": 0}, "layers must be an integer >= 1"),
    ({"survival_rate": 1.5}, r"survival_rate must be a finite number in \(0, 1\]"),
    ({"dispersion": float("nan")}, "dispersion must be a finite number > 0"),
    ({"joint_latents": "yes"}, "joint_latents must be True or False"),
    ({"resampling": "fancy"}, "expected one of"),
])
def test_bad_options_say_what_was_expected(options, match):
    with pytest.raises(ValueError, match=match):
        R.RefineConfig(**options)


def test_bad_requests_are_data_errors(model, walk35):
    with pytest.raises(ValueError, match="unknown refine option"):
        R.config_of("latent", {"stepz": 3})
    with pytest.raises(DataError, match="needs an H-GPLVM"):
        R.refine_frames(ToyModel(), None, jnp.zeros((2, 2)), jax.random.PRNGKey(0), R.RefineConfig())
    with pytest.raises(DataError, match="refine 'bogus': expected one of none, latent, pose, pose-apf"):
        estimate(model, walk35, refine="bogus", progress=False)
    with pytest.raises(DataError, match="num_best must be"):
        estimate(model, walk35, refine="latent", refine_options={"num_best": -1}, progress=False)


def test_a_backed_off_model_is_refined_through_its_hgplvm(model, frames, search, refined):
    deepest = model.backed_off(len(model.levels) - 1)
    assert R.hgplvm_of(deepest) is model
    r, _ = R.refine_frames(deepest, search, frames[1], jax.random.PRNGKey(1), CONFIGS["latent"])
    np.testing.assert_allclose(np.asarray(r.poses), np.asarray(refined["latent"][0].poses), rtol=1e-4, atol=1e-3)


def test_estimate_counts_search_plus_refinement(model, data_dir):
    """estimate(refine=...): evaluations are the search's plus the refinement's,
    and the search is the one estimate() makes without refinement.  (Four
    frames run as chunks of two with the module's settings: nothing new to compile.)"""
    from hgp_ppl import load_trial
    from samplers.base import Result

    trial = load_trial("35_01", range(1, 17, 4), data_dir=data_dir)  # 4 frames
    c = CONFIGS["latent"]
    opts = {"num_best": c.num_best, "steps": c.steps, "learning_rate": c.learning_rate}
    plain = estimate(model, trial, particles=N, layers=LAYERS, seed=4, progress=False)
    ref = estimate(model, trial, particles=N, layers=LAYERS, seed=4, progress=False, refine="latent",
                   refine_options=opts)
    per_frame = N + c.num_best * (c.steps + 1)  # the likelihood of all N to pick the K, then K optimisations
    assert plain.refine == "none" and plain.refine_evaluations == 0
    assert plain.logdensity_evaluations == 4 * N * LAYERS
    assert ref.refine == "latent" and ref.refine_evaluations == 4 * per_frame
    assert ref.logdensity_evaluations == plain.logdensity_evaluations + ref.refine_evaluations
    assert ref.poses.shape == (4, c.num_best, 50) and ref.refine_seconds >= 0
    js = ref.to_json()
    assert (js["refine"], js["refine_evaluations"]) == ("latent", 4 * per_frame) and "refine_seconds" in js
    assert plain.to_json()["refine"] == "none"
    # Refining the plain run's particles reproduces the refined estimate
    # (latent has no randomness), so the search was the same.
    first = slice(0, 2)
    search = Result(jax.tree.map(lambda v: v[first], plain.particles), plain.weights[first], plain.poses[first],
                    plain.expected_pose[first], None, np.full(2, N * LAYERS), plain.components[first])
    obs = jax.vmap(observe)(jnp.asarray(plain.truth_markers[first]))
    again, _ = R.refine_frames(model, search, obs, jax.random.PRNGKey(0), R.config_of("latent", opts))
    np.testing.assert_allclose(np.asarray(again.poses), ref.poses[first], rtol=1e-3, atol=1e-2)
    assert np.mean(ref.optimistic_error_mm) < np.mean(plain.optimistic_error_mm)


def test_equally_weighted_draws_are_ranked_by_likelihood(model, frames, search):
    """An MCMC sampler's draws carry equal weights: the K refined are still the
    K of largest likelihood (not the first K), here K = 1 with the best last."""
    one = jax.tree.map(lambda v: v[0], search)
    obs = jax.tree.map(lambda v: v[0], frames[1])
    ll = np.asarray(jax.vmap(lambda p: R.log_likelihood(model, p, {}, obs))(one.poses))
    order = np.argsort(ll)  # the best particle moves to the end, weights made equal
    draws = one._replace(particles=jax.tree.map(lambda v: v[order], one.particles), poses=one.poses[order],
                         weights=jnp.full(N, 1.0 / N), components=one.components[order])
    cfg = R.RefineConfig("latent", num_best=1, steps=1)
    r, _ = jax.jit(R.refine, static_argnums=4)(model, draws, obs, jax.random.PRNGKey(0), cfg)
    best = {k: v[-1] for k, v in draws.particles.items()}
    leaves = {leaf: best[leaf] for leaf, _ in model.leaf_channels}
    assert float(r.info.start[0]) == pytest.approx(float(R.latent_logdensity(model, leaves, {}, obs)), rel=1e-5)
