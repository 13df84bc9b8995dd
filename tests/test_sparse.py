"""Sparse GP nodes, RBF root dynamics and root draws over activities of unequal length.

The sparse likelihoods and predictives are checked against dense NumPy
computations of the same formulas (Q = K_NM K_MM⁻¹ K_MN built explicitly) and
against the full GP when the inducing inputs are the training inputs.
"""

from __future__ import annotations

import contextlib
import io
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import multivariate_normal

from hgp_ppl.gp import JITTER, log_marginal_likelihood, posterior, predict
from hgp_ppl.kernels import RBFBiasParams, rbf_bias
from hgp_ppl.sparse import APPROXIMATIONS, initial_inducing, sparse_log_likelihood, sparse_posterior

P = RBFBiasParams(*np.log([1.3, 0.7, 0.1, 0.05]))


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(30, 2))
    Y = np.sin(X @ rng.normal(size=(2, 3))) + 0.1 * rng.normal(size=(30, 3))
    Z = X[::3] + 0.05 * rng.normal(size=(10, 2))
    return X, Y, Z


def _dense(p, Z, X, approximation):
    """Q and Λ as dense float64 NumPy matrices (the textbook formulas)."""
    with jax.enable_x64(True):
        Kmm = np.asarray(rbf_bias(p, Z, Z)) + JITTER * np.eye(len(Z))
        Knm = np.asarray(rbf_bias(p, X, Z))
        Knn = np.asarray(rbf_bias(p, X, X))
    Q = Knm @ np.linalg.solve(Kmm, Knm.T)
    noise = np.exp(p.log_noise) + JITTER
    lam = noise + np.diag(Knn - Q) if approximation == "fitc" else np.full(len(X), noise)
    return Kmm, Knm, Knn, Q, lam, noise


@pytest.mark.parametrize("approximation", APPROXIMATIONS)
def test_sparse_likelihood_matches_the_dense_formula(data, approximation):
    X, Y, Z = data
    _, _, Knn, Q, lam, noise = _dense(P, Z, X, approximation)
    expected = sum(multivariate_normal(np.zeros(len(X)), Q + np.diag(lam)).logpdf(Y[:, d]) for d in range(3))
    if approximation == "vfe":
        expected -= 3 * np.trace(Knn - Q) / (2 * noise)
    with jax.enable_x64(True):
        got = float(sparse_log_likelihood(P, Z, X, Y, approximation))
    assert got == pytest.approx(expected, abs=1e-5)  # Q has rank M: the dense route loses digits


@pytest.mark.parametrize("approximation", APPROXIMATIONS)
def test_inducing_inputs_at_the_training_inputs_give_the_full_gp(data, approximation):
    X, Y, _ = data
    with jax.enable_x64(True):
        full = float(log_marginal_likelihood(P, X, Y))
        sparse = float(sparse_log_likelihood(P, X, X, Y, approximation))
        ps, pf = sparse_posterior(P, X, X, Y, approximation=approximation), posterior(P, X, Y)
        x = jnp.array([0.3, -0.2])
        (ms, vs), (mf, vf) = predict(ps, x), predict(pf, x)
    assert sparse == pytest.approx(full, abs=1e-3)  # the jitter on K_MM is all that differs
    np.testing.assert_allclose(ms, mf, atol=1e-5)
    np.testing.assert_allclose(vs, vf, atol=1e-5)


def test_the_variational_bound_is_below_the_exact_likelihood(data):
    X, Y, Z = data
    with jax.enable_x64(True):
        exact = float(log_marginal_likelihood(P, X, Y))
        for k in range(5):
            Zk = Z + 0.3 * np.random.default_rng(k).normal(size=Z.shape)
            assert float(sparse_log_likelihood(P, Zk, X, Y, "vfe")) <= exact + 1e-9


@pytest.mark.parametrize("approximation", APPROXIMATIONS)
def test_sparse_predictive_matches_the_dense_formula(data, approximation):
    X, Y, Z = data
    Kmm, Knm, _, _, lam, _ = _dense(P, Z, X, approximation)
    Sigma = np.linalg.inv(Kmm + Knm.T @ (Knm / lam[:, None]))
    x = np.array([[0.4, 0.1]])
    with jax.enable_x64(True):
        k = np.asarray(rbf_bias(P, x, Z))[0]
        kxx = float(np.exp(P.log_variance) + np.exp(P.log_bias))
        mean = k @ Sigma @ Knm.T @ (Y / lam[:, None])
        var = kxx - k @ (np.linalg.inv(Kmm) - Sigma) @ k + np.exp(P.log_noise)
        post = sparse_posterior(P, Z, X, Y, approximation=approximation)
        m, v = predict(post, jnp.asarray(x[0]))
    assert post.X.shape == Z.shape and post.L_inv.shape == (len(Z), len(Z))  # O(M) per prediction
    np.testing.assert_allclose(m, mean, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(v, np.full(3, var), rtol=1e-6)


def test_unknown_approximation_is_refused(data):
    X, Y, Z = data
    with pytest.raises(ValueError, match="vfe, fitc, dtc"):
        sparse_log_likelihood(P, Z, X, Y, "pitc")


def test_initial_inducing_inputs_are_evenly_spaced_rows():
    X = np.arange(20.0).reshape(10, 2)
    np.testing.assert_array_equal(initial_inducing(X, 4), X[[0, 3, 6, 9]])


# ---------------------------------------------------------------- training and model files


@pytest.fixture(scope="module")
def sparse_fit(train_trials):
    """The §5.1 training set (2 × 40 frames), 60 iterations, 12 inducing inputs per
    node; the second activity's root is sparse, the first's full."""
    from hgp_ppl.training import FitConfig, fit

    trials = list(train_trials)
    config = FitConfig(iterations=60, inducing=12, inducing_per_node=(("head", 0), ("root", 30)),
                       approximation="vfe")
    return fit(trials, config=config, dynamics=["periodic", "rbf"], progress=False), trials


def test_sparse_fit_has_the_configured_inducing_inputs(sparse_fit):
    trained, _ = sparse_fit
    non_root = [n for n in trained.tree.names if n != "root"]
    assert set(trained.inducing) == set(non_root) - {"head"}
    assert all(z.shape == (12, 2) for z in trained.inducing.values())
    # The root's override (30) is below both activities' 40 frames: both roots are sparse.
    assert sorted(trained.root_inducing) == [0, 1] and trained.root_inducing[0].shape == (30, 2)
    assert [a.dynamics for a in trained.activities] == ["periodic", "rbf"]
    # The inducing inputs were optimised: they moved away from the rows they started on.
    start = initial_inducing(trained.latents["left_leg"], 12)
    assert not np.allclose(trained.inducing["left_leg"], start, atol=1e-3)
    assert np.isfinite(trained.objective).all() and trained.objective[-1] < trained.objective[0]


def test_sparse_model_predicts_over_inducing_inputs_and_round_trips(sparse_fit, tmp_path):
    from hgp_ppl.model import HGPLVM

    trained, trials = sparse_fit
    model = HGPLVM(trained, trials[0].skeleton)
    assert model.posteriors["left_leg"].X.shape == (12, 2)
    assert model.posteriors["head"].X.shape == (80, 2)  # the full GP the override asked for
    np.testing.assert_allclose(model.node_latents["left_leg"], trained.latents["left_leg"], rtol=1e-6)
    # The root prior is the kernel density over the training root latents, not the inducing inputs.
    h2 = model.root_bandwidth**2
    x = trained.root_latents[1][3] + 0.1
    d2 = ((x - trained.root_latents[1]) ** 2).sum(-1)
    kde = np.log(np.mean(np.exp(-0.5 * d2 / h2) / (2 * np.pi * h2)))
    assert float(model.log_root_prior(jnp.asarray(x), 1)) == pytest.approx(kde, rel=1e-4)
    err = float(np.mean(model.reconstruction_error_mm()))
    assert err < 60.0, err  # decoding the learned latents reproduces the training poses

    path = tmp_path / "sparse.npz"
    model.save(path)
    again = HGPLVM.load(path)
    assert again.trained.config == trained.config
    assert [a.dynamics for a in again.trained.activities] == ["periodic", "rbf"]
    for n, z in trained.inducing.items():
        np.testing.assert_array_equal(again.trained.inducing[n], z)
    pos, _ = model.training_position(5)
    np.testing.assert_allclose(again.decode(pos), model.decode(pos), rtol=1e-6)


def test_model_file_with_wrong_inducing_inputs_is_refused(sparse_fit, tmp_path):
    import zipfile

    from hgp_ppl.errors import ParseError
    from hgp_ppl.model import HGPLVM

    trained, trials = sparse_fit
    good = tmp_path / "good.npz"
    HGPLVM(trained, trials[0].skeleton).save(good)
    bad = tmp_path / "bad.npz"
    with zipfile.ZipFile(good) as zin, zipfile.ZipFile(bad, "w") as zout:
        for item in zin.infolist():
            if item.filename == "inducing/left_leg.npy":
                buf = io.BytesIO()
                np.save(buf, np.zeros((5, 2)))
                zout.writestr(item.filename, buf.getvalue())
            else:
                zout.writestr(item, zin.read(item.filename))
    with pytest.raises(ParseError, match=r"bad\.npz.*inducing/left_leg.*\(12, 2\)"):
        HGPLVM.load(bad)


def test_fit_refuses_bad_sparse_options(train_trials):
    from hgp_ppl.errors import DataError
    from hgp_ppl.training import FitConfig, fit

    with pytest.raises(DataError, match="not a node of the tree"):
        fit(train_trials, config=FitConfig(inducing_per_node=(("elbow", 3),)), progress=False)
    with pytest.raises(DataError, match="unknown sparse approximation"):
        fit(train_trials, config=FitConfig(inducing=5, approximation="pitc"), progress=False)
    with pytest.raises(DataError, match="unknown dynamics prior 'linear'"):
        fit(train_trials, dynamics=["periodic", "linear"], progress=False)


# ---------------------------------------------------------------- dynamics


def test_rbf_dynamics_do_not_wrap_around_and_match_the_periodic_locally():
    from hgp_ppl.state import FitConfig
    from hgp_ppl.training import dynamics_covariance

    with jax.enable_x64(True):
        per = np.asarray(dynamics_covariance(40, FitConfig(), "periodic"))
        rbf = np.asarray(dynamics_covariance(40, FitConfig(), "rbf"))
    assert per[0, -1] == pytest.approx(per[0, 1])  # the cycle's last frame leads back to its first
    assert rbf[0, -1] < 1e-8  # a one-off motion's ends are unrelated: exp(-(2π)²/2)
    t = 2 * np.pi / 39
    assert rbf[0, 1] == pytest.approx(np.exp(-0.5 * t**2))
    assert rbf[0, 1] == pytest.approx(per[0, 1], abs=2e-3)  # equally smooth frame to frame


def test_training_specs_name_their_dynamics():
    from hgp_ppl.training import load_training_trials, parse_training_spec

    assert parse_training_spec("49_18:1:600:4:rbf") == ("49_18:1:600:4", "rbf")
    assert parse_training_spec("86_07:2052:2212:4:periodic") == ("86_07:2052:2212:4", "periodic")
    assert parse_training_spec("86_07:2052:2212:4") == ("86_07:2052:2212:4", "periodic")
    assert parse_training_spec("86_07") == ("86_07", "periodic")
    trials = load_training_trials(["86_07:2052:2100:4:rbf"], skeleton="35")
    assert list(trials[0].frame_numbers) == list(range(2052, 2100, 4))


# ---------------------------------------------------------------- root draws


def test_particles_spread_equally_over_activities_of_unequal_length(sparse_fit):
    from hgp_ppl.model import HGPLVM

    trained, trials = sparse_fit
    model = HGPLVM(trained, trials[0].skeleton)
    # Shorten activity 0 to 10 frames (the draw reads only the training root latents).
    model.root_sizes = (10, 40)
    model.root_latents_all = jnp.concatenate([jnp.asarray(trained.root_latents[0][:10]),
                                              jnp.asarray(trained.root_latents[1])])
    model.root_activity_all = jnp.asarray([0] * 10 + [1] * 40, jnp.int32)
    x, a = model.sample_roots(jax.random.key(0), 40_000, 0.0)
    share = float(jnp.mean(a == 0))
    assert abs(share - 0.5) < 0.01, share  # an activity per draw, not a frame: 1/2, not 10/50
    first = np.asarray(x[np.asarray(a) == 0])
    picked = {tuple(np.round(r, 5)) for r in first}
    assert picked == {tuple(np.round(r, 5)) for r in np.asarray(model.root_latents_all[:10])}


def test_equal_length_activities_draw_frames_uniformly(model):
    _, a = model.sample_roots(jax.random.key(1), 40_000, 0.0)
    assert abs(float(jnp.mean(a == 0)) - 0.5) < 0.01
    # The draw is one uniform index over all training root latents (the published stream).
    i = jax.random.randint(jax.random.split(jax.random.key(1))[0], (40_000,), 0, 80)
    np.testing.assert_array_equal(np.asarray(a), np.asarray(model.root_activity_all[i]))


# ---------------------------------------------------------------- the command line


def test_cli_trains_a_sparse_model_with_rbf_dynamics(data_dir, tmp_path):
    from hgp_ppl.cli import main
    from hgp_ppl.io import load_model

    out = io.StringIO()
    path = tmp_path / "m.npz"
    with contextlib.redirect_stdout(out):
        code = main(["train", "--train", "86_07:2052:2212:4", "--train", "143_25:202:282:2:rbf",
                     "--inducing", "16", "--inducing", "root=0", "--approximation", "vfe", "--iterations", "5",
                     "--out", str(path), "--quiet", "--data-dir", str(data_dir)])
    assert code == 0
    trained, _, extra = load_model(path)
    assert extra["train"] == ["86_07:2052:2212:4", "143_25:202:282:2:rbf"]
    assert [a.dynamics for a in trained.activities] == ["periodic", "rbf"]
    assert trained.config.inducing == 16 and trained.config.approximation == "vfe"
    assert trained.root_inducing == {} and len(trained.inducing) == 8
    assert re.search(r"^sparse nodes \(vfe, inducing inputs\): .*lower_body 16", out.getvalue(), re.MULTILINE)


@pytest.mark.parametrize("value, message", [("many", "expected M or NODE=M"), ("=4", "expected M or NODE=M"),
                                            ("elbow=4", "no such node")])
def test_cli_refuses_bad_inducing_options(data_dir, tmp_path, capsys, value, message):
    from hgp_ppl.cli import main

    code = main(["train", "--train", "86_07:2052:2212:4", "--inducing", value, "--out", str(tmp_path / "m.npz"),
                 "--data-dir", str(data_dir)])
    assert code == 2
    assert message in capsys.readouterr().err
