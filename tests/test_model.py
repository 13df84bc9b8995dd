"""The trained H-GPLVM as a generative model, on the two §5.1 training cycles."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hgp_ppl.errors import ParseError
from hgp_ppl.metrics import marker_error_mm
from hgp_ppl.model import HGPLVM
from hgp_ppl.observation import Markers3D, Orthographic2D, observe


def test_training_is_deterministic_and_reports_progress(trained, train_trials):
    from hgp_ppl.training import FitConfig, fit

    seen = []
    again = fit(train_trials, config=FitConfig(iterations=200), progress=False,
                callback=lambda i, v: seen.append((i, v)))
    for n in trained.latents:
        np.testing.assert_array_equal(again.latents[n], trained.latents[n])
    assert seen and seen[0][0] == 25
    assert len(trained.objective) >= 100
    assert trained.objective[-1] < trained.objective[0]


def test_decoding_training_latents_reproduces_training_markers(model):
    err = np.asarray(model.reconstruction_error_mm())
    assert err.shape == (80,)
    assert err.mean() < 20.0


def test_structure_matches_fig1(model):
    assert model.levels == (("root",), ("lower_body", "abdomen", "upper_body"),
                            ("left_leg", "right_leg", "left_arm", "head", "right_arm"))
    assert model.activities == ("86_07", "91_26")
    names = model.marker_names
    assert {names[i] for i in model.markers_of["right_arm"]} == {"rshoulder", "relbow", "rwrist"}
    assert set(model.markers_of["lower_body"]) == set(model.markers_of["left_leg"]) | set(model.markers_of["right_leg"])


def test_conditionals_are_gaussians_from_the_trained_gp(model, trained):
    # At a training root latent, the child mean is close to that frame's child latent.
    tr, a = model.training_position(5)
    mu, var = model.conditional("lower_body", tr["root"], a)
    assert mu.shape == (2,) and np.all(np.asarray(var) > 0)
    np.testing.assert_allclose(mu, trained.latents["lower_body"][5], atol=0.15)
    mu, var = model.pose_conditional("left_leg", tr["left_leg"])
    np.testing.assert_allclose(mu, trained.poses[5, trained.leaf_channels["left_leg"]], atol=3.0)


def test_ancestral_samples_look_like_their_activity(model):
    truth = model.training_markers()
    keys = jax.random.split(jax.random.PRNGKey(0), 200)
    for a in (0, 1):
        traces = jax.jit(jax.vmap(lambda k, a=a: model.sample(k, a)))(keys)
        sm = jax.vmap(lambda t: model.markers(model.decode(t)))(traces)
        d = np.asarray(marker_error_mm(sm[:, None], truth[None]))  # (200, 80)
        nearest = d.argmin(1)
        own = (nearest // 40 == a).mean()
        assert own > 0.9, f"activity {a}: only {own:.0%} of samples nearest their own activity"
        assert d.min(1).mean() < 60.0


def test_sampling_below_a_node_keeps_the_rest(model):
    t, a = model.training_position(3)
    s = model.sample(jax.random.PRNGKey(1), a, from_node="upper_body", position=t)
    for n in ("root", "lower_body", "abdomen", "left_leg", "right_leg", "upper_body"):
        np.testing.assert_array_equal(s[n], t[n])
    assert not np.allclose(s["left_arm"], t["left_arm"])


def test_logdensity_finite_for_random_traces_and_compiles_once(model):
    traces = jax.vmap(lambda k: model.sample(k, 1))(jax.random.split(jax.random.PRNGKey(2), 64))
    traces = jax.tree.map(lambda x: x, traces)
    traces = {k: v + 0.5 * jax.random.normal(jax.random.PRNGKey(3), v.shape) for k, v in traces.items()}
    obs = observe(model.training_markers()[0])
    count = {"n": 0}

    def f(t, o):
        count["n"] += 1
        return model.logdensity(t, o)

    fj = jax.jit(jax.vmap(f, in_axes=(0, None)))
    v1 = np.asarray(fj(traces, obs))
    v2 = np.asarray(fj(jax.tree.map(lambda x: x * 1.0, traces),
                       observe(model.training_markers()[7])))
    assert np.all(np.isfinite(v1)) and np.all(np.isfinite(v2))
    assert count["n"] == 1
    one = float(model.logdensity(jax.tree.map(lambda x: x[0], traces), obs))
    assert one == pytest.approx(float(v1[0]), rel=1e-4, abs=1e-2)
    # logdensity is exactly log_prior + likelihood of the decoded markers.
    t0 = jax.tree.map(lambda x: x[0], traces)
    parts = model.log_prior(t0) + model.observation_model.log_likelihood(model.markers(model.decode(t0)), obs)
    assert float(parts) == pytest.approx(one, rel=1e-5)


def test_observation_models_closed_form():
    m = jnp.zeros((15, 3)).at[0].set(jnp.array([0.0, 100.0, 40.0]))
    z = jnp.zeros((15, 3))
    assert float(Markers3D(sigma_mm=10.0).log_likelihood(m, observe(z))) == pytest.approx(-0.5 * 11600 / 100)
    mask = jnp.ones(15).at[0].set(0.0)
    assert float(Markers3D().log_likelihood(m, observe(z, mask))) == 0.0
    trunc = Markers3D(sigma_mm=1.0, truncate_mm=30.0)
    assert float(trunc.log_likelihood(m, observe(z))) == pytest.approx(-0.5 * 900)
    cam = Orthographic2D(sigma_mm=1.0, scale=2.0)
    img = cam.render(m)  # no position: the pelvis where the markers put it
    np.testing.assert_allclose(img[0], [2 * 40.0, 200.0])
    # The offset is relative to the anchor, the observed pelvis (u = 80 / scale = 40 mm):
    # hypothesis pelvis at 40 + 5 = 45 mm, rendered at 2 · (40 + 45).
    obs = observe(img)
    np.testing.assert_allclose(cam.render(m, {"pelvis_offset": 5.0}, obs)[0], [2 * 85.0, 200.0])
    zero_root = m.at[:, 2].set(0.0)  # markers with zero root: the anchor puts the pelvis back
    assert float(cam.log_likelihood(zero_root, obs, {"pelvis_offset": 0.0})) == pytest.approx(
        -0.5 * np.sum((2 * 40.0 * (np.arange(15) != 0)) ** 2))
    assert float(cam.log_prior({"pelvis_offset": 0.0})) == pytest.approx(-0.5 * np.log(2 * np.pi) - np.log(50.0))


def test_save_and_load_round_trip(model, tmp_path):
    path = tmp_path / "m.npz"
    model.save(path)
    back = HGPLVM.load(path)
    t, _ = model.training_position(11)
    np.testing.assert_allclose(back.decode(t), model.decode(t), rtol=1e-6)
    assert back.activities == model.activities
    with open(path, "rb") as fh:
        assert b"pickle" not in fh.read(200)


def test_corrupt_and_mismatched_model_files(model, tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip file at all")
    with pytest.raises(ParseError, match="bad.npz"):
        HGPLVM.load(bad)
    with pytest.raises(ParseError, match="no such model file"):
        HGPLVM.load(tmp_path / "missing.npz")
    good = tmp_path / "good.npz"
    model.save(good)
    import json

    with np.load(good) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(arrays["meta.json"].tobytes())
    meta["version"] = 99
    arrays["meta.json"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    np.savez(tmp_path / "future.npz", **arrays)
    with pytest.raises(ParseError, match="version 99"):
        HGPLVM.load(tmp_path / "future.npz")
    meta["version"] = 1
    arrays["meta.json"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    del arrays["latents/head"]
    np.savez(tmp_path / "partial.npz", **arrays)
    with pytest.raises(ParseError, match="latents/head"):
        HGPLVM.load(tmp_path / "partial.npz")
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good.read_bytes()[:500])
    with pytest.raises(ParseError, match="truncated.npz"):
        HGPLVM.load(truncated)


def test_marker_error_masks_per_frame():
    truth = jnp.zeros((2, 3, 2))
    pts = jnp.asarray([[[3.0, 4.0], [0.0, 0.0], [0.0, 10.0]], [[0.0, 1.0], [0.0, 2.0], [0.0, 3.0]]])
    mask = jnp.asarray([[1.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(marker_error_mm(pts, truth, mask), [2.5, 3.0])
    np.testing.assert_allclose(marker_error_mm(pts, truth), [5.0, 2.0])


def test_a_tree_with_an_unknown_bone_is_refused(train_trials):
    from hgp_ppl.errors import DataError
    from hgp_ppl.hierarchy import tree_from_parents
    from hgp_ppl.training import FitConfig, fit

    tree = tree_from_parents({"root": None, "legs": "root", "rest": "root"},
                             {"legs": ("lfemur", "rfemurr"), "rest": ("lowerback",)})
    with pytest.raises(DataError, match="rfemurr"):
        fit(train_trials, tree=tree, config=FitConfig(iterations=2), progress=False)
