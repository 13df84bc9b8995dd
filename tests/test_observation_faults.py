"""Faults in observations (issue 10): NaN or inf marks a missing marker, a
likelihood never multiplies a missing marker's value, a frame no particle of
which can be weighed falls back to equal weights (flagged, and warned about by
``estimate``), and a fuzz of odd observations through ``observe`` and the
samplers: either a documented ValueError or a result with nothing non-finite."""

from __future__ import annotations

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hgp_ppl.observation import Markers3D, Observation, Orthographic2D, observe
from samplers import base

N, R = 8, 3  # a tiny APF: compilation dominates, so every test here shares it
KEY = jax.random.PRNGKey(0)
FUZZ = settings(max_examples=25, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module")
def truth(model):
    return np.asarray(model.training_markers()[5])  # (15, 3) mm


@pytest.fixture(scope="module")
def apf8(model):
    return base.make("apf", model, num_particles=N, num_layers=R)


def run1(sampler, obs):
    """One frame through ``run_frames`` (so every APF search here, and
    ``estimate``'s chunks of one frame, share one compilation)."""
    r = sampler.run_frames(KEY[None], jax.tree.map(lambda x: jnp.asarray(x)[None], obs))
    return jax.tree.map(lambda x: x[0], r)


def _all_finite(result) -> bool:
    return all(bool(np.isfinite(np.asarray(x)).all()) for x in (result.weights, result.poses, result.expected_pose))


# ---------------------------------------------------------------- NaN means missing


def test_nan_at_a_masked_marker_is_harmless(apf8, truth):
    """The issue's repro: a NaN at a masked-out marker gave weights of inf and
    a NaN expected pose (mask · d² = 0 · NaN).  Now the marker is never read."""
    t = jnp.asarray(truth).at[8].set(jnp.nan)
    mask = jnp.ones(15).at[8].set(0)
    r = run1(apf8, observe(t, mask))
    assert _all_finite(r)
    assert float(r.weights.sum()) == pytest.approx(1.0, abs=1e-5)
    clean = run1(apf8, observe(jnp.asarray(truth), mask))  # what marker 8 holds does not matter
    np.testing.assert_allclose(np.asarray(r.weights), np.asarray(clean.weights), rtol=1e-6)
    assert not np.asarray(r.info.no_finite_likelihood).any()


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_observe_treats_nonfinite_points_as_missing(truth, bad):
    t = truth.copy()
    t[3, 1] = bad
    obs = observe(t)
    expected = np.ones(15)
    expected[3] = 0
    np.testing.assert_array_equal(np.asarray(obs.mask), expected)
    assert np.isfinite(np.asarray(obs.points)).all() and np.all(np.asarray(obs.points)[3] == 0)
    np.testing.assert_array_equal(np.asarray(obs.points)[4:], truth[4:])
    # the same under vmap (a batch of frames)
    batch = jax.vmap(observe)(np.stack([t, truth]))
    np.testing.assert_array_equal(np.asarray(batch.mask), np.stack([expected, np.ones(15)]))
    assert np.isfinite(np.asarray(batch.points)).all()


def test_likelihoods_never_read_a_missing_marker(truth):
    """Even an Observation built by hand with NaN at masked markers gives a
    finite likelihood, equal to the one with any other value there, and a
    finite gradient."""
    mask = np.ones(15)
    mask[[0, 8]] = 0  # marker 0 is the pelvis: the 2D model's anchor
    hypothesis = jnp.asarray(truth) + 7.0
    for om in (Markers3D(), Markers3D(truncate_mm=30.0)):
        nan_pts, zero_pts = truth.copy(), truth.copy()
        nan_pts[[0, 8]], zero_pts[[0, 8]] = np.nan, 0.0
        ll = om.log_likelihood(hypothesis, Observation(jnp.asarray(nan_pts), jnp.asarray(mask)))
        ref = om.log_likelihood(hypothesis, Observation(jnp.asarray(zero_pts), jnp.asarray(mask)))
        assert np.isfinite(float(ll)) and float(ll) == pytest.approx(float(ref))
        grad = jax.grad(lambda m, om=om, p=nan_pts: om.log_likelihood(m, Observation(jnp.asarray(p),
                                                                                   jnp.asarray(mask))))(hypothesis)
        assert np.isfinite(np.asarray(grad)).all()
    ortho = Orthographic2D()
    image = np.asarray(ortho.render(jnp.asarray(truth)))
    nan_img, zero_img = image.copy(), image.copy()
    nan_img[[0, 8]], zero_img[[0, 8]] = np.nan, 0.0
    pos = {"pelvis_offset": jnp.asarray(3.0)}
    ll = ortho.log_likelihood(hypothesis, Observation(jnp.asarray(nan_img), jnp.asarray(mask)), pos)
    ref = ortho.log_likelihood(hypothesis, Observation(jnp.asarray(zero_img), jnp.asarray(mask)), pos)
    assert np.isfinite(float(ll)) and float(ll) == pytest.approx(float(ref))
    assert np.isfinite(float(ortho.anchor(Observation(jnp.asarray(nan_img), jnp.asarray(mask)))))


def test_likelihood_refuses_an_observation_of_another_shape(truth):
    """A (1, 3) observation used to broadcast silently against the 15 markers."""
    with pytest.raises(ValueError, match=r"expected points \(15, 3\) and mask \(15,\)"):
        Markers3D().log_likelihood(jnp.asarray(truth), Observation(jnp.asarray(truth[:1]), jnp.ones(1)))
    image = Orthographic2D().render(jnp.asarray(truth))
    with pytest.raises(ValueError, match=r"15 markers in 3D"):
        Markers3D().log_likelihood(jnp.asarray(truth), observe(image))


# ---------------------------------------------------------------- nothing to weigh


@pytest.mark.parametrize("how", ["observed NaN", "huge point"])
def test_apf_falls_back_to_equal_weights_when_no_particle_can_be_weighed(apf8, truth, how):
    """Every particle's likelihood non-finite: equal weights, flagged, not NaN."""
    if how == "observed NaN":  # built by hand, bypassing observe
        obs = Observation(jnp.asarray(truth).at[8].set(jnp.nan), jnp.ones(15))
    else:  # finite, but its squared distance overflows float32
        obs = observe(jnp.asarray(truth).at[3].set(1e30))
    r = run1(apf8, obs)
    assert _all_finite(r)
    np.testing.assert_allclose(np.asarray(r.weights), 1.0 / N, rtol=1e-6)
    assert np.asarray(r.info.no_finite_likelihood).all()
    assert not np.asarray(run1(apf8, observe(truth)).info.no_finite_likelihood).any()


def test_estimate_warns_naming_the_frames_it_could_not_weigh(model, data_dir):
    from hgp_ppl import load_trial
    from hgp_ppl.estimate import EstimateWarning, estimate

    trial = load_trial("35_01", [1, 5], data_dir=data_dir)
    with pytest.warns(EstimateWarning, match=r"no particle had a finite likelihood at frame\(s\) 1, 5"):
        e = estimate(model, trial, particles=N, layers=R, noise_mm=1e30, progress=False)
    assert np.isfinite(e.weights).all() and np.isfinite(e.expected_pose).all()
    np.testing.assert_allclose(e.weights, 1.0 / N, rtol=1e-6)
    with warnings.catch_warnings():
        warnings.simplefilter("error", EstimateWarning)  # a clean run warns about nothing
        estimate(model, trial, particles=N, layers=R, progress=False)


# ---------------------------------------------------------------- fuzzing

ODD_VALUES = st.sampled_from([np.nan, np.inf, -np.inf, 1e30, -1e30, 3e38, 0.0, 1e6, -1e6])
EDITS = st.lists(st.tuples(st.integers(0, 14), st.integers(0, 2),
                           st.one_of(ODD_VALUES, st.floats(-3000, 3000, width=32))), max_size=6)
SHAPES = st.sampled_from([(15, 3)] * 6 + [(3,), (2, 15, 3), (14, 3), (15, 2), (0, 3), ()])
MASK_VALUES = st.sampled_from([0.0, 1.0, 1.0, 1.0, -1.0, 0.5, 2.0, np.nan])
MASKS = st.one_of(st.none(), st.just(np.zeros(15)), st.lists(st.booleans(), min_size=15, max_size=15),
                  st.lists(MASK_VALUES, min_size=15, max_size=15), st.lists(MASK_VALUES, min_size=14, max_size=14))


@st.composite
def observations(draw, truth):
    shape = draw(SHAPES)
    if shape == (15, 3):
        points = truth.astype(np.float64).copy()
        for m, d, v in draw(EDITS):
            points[m, d] = v
    else:
        points = np.resize(truth.astype(np.float64), shape)
    mask = draw(MASKS)
    return points, None if mask is None else np.asarray(mask)


def _observe_or_documented_error(points, mask):
    """The observation, or None where observe raised its documented ValueError."""
    try:
        return observe(points, mask)
    except ValueError as err:
        assert str(err).startswith("observe: "), err
        return None


def _check_run(run, obs, *, allowed=()):
    """``run(obs)`` gives a result with nothing non-finite, or a ValueError
    whose message matches one of ``allowed`` (documented refusals)."""
    try:
        r = run(obs)
    except ValueError as err:
        assert any(a in str(err) for a in ("for a model of 15 markers", *allowed)), err
        return
    assert _all_finite(r), (np.asarray(r.weights), np.asarray(r.expected_pose))
    assert float(np.sum(np.asarray(r.weights))) == pytest.approx(1.0, abs=1e-4)


def test_fuzz_observations_through_the_apf(apf8, truth):
    @FUZZ
    @given(observations(truth))
    def check(case):
        obs = _observe_or_documented_error(*case)
        if obs is not None:
            _check_run(lambda o: run1(apf8, o), obs)

    check()


@pytest.fixture(scope="module")
def tiny_others(model):
    from samplers import emcee as se

    walkers = 2 * se.layout(model).size  # the fewest emcee allows
    out = {"emcee": base.make("emcee", model, num_walkers=walkers, num_steps=1)}
    pytest.importorskip("blackjax")
    out["smc"] = base.make("smc", model, num_particles=N, num_mcmc_steps=1, max_stages=3)
    return out


@pytest.mark.parametrize("name", ["emcee", "smc"])
def test_fuzz_observations_through_emcee_and_smc(tiny_others, truth, name):
    """emcee refuses an initial ensemble with non-finite log-densities (its
    documented ValueError); SMC maps them to a very low finite value."""
    s = tiny_others[name]
    allowed = ("non-finite log-densities",) if name == "emcee" else ()

    @settings(FUZZ, max_examples=10)
    @given(observations(truth))
    def check(case):
        obs = _observe_or_documented_error(*case)
        if obs is not None:
            _check_run(lambda o: s.run(KEY, o), obs, allowed=allowed)

    check()


def test_smc_and_emcee_on_an_observation_nothing_can_weigh(tiny_others, truth):
    """Every log-likelihood -inf (a point at 1e30 mm): SMC's weights stay equal
    and normalised (they used to sum to N: BlackJAX's logsumexp at the -1e30
    floor loses log N); emcee refuses with its documented ValueError."""
    obs = observe(jnp.asarray(truth).at[3].set(1e30))
    r = tiny_others["smc"].run(KEY, obs)
    assert _all_finite(r)
    np.testing.assert_allclose(np.asarray(r.weights), 1.0 / N, rtol=1e-5)
    with pytest.raises(ValueError, match="non-finite log-densities"):
        tiny_others["emcee"].run(KEY, obs)
