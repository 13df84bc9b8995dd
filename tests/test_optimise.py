"""The compiled L-BFGS of the trainers (hgp_ppl.optimise) on problems with known answers."""

from __future__ import annotations

import dataclasses
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize

from hgp_ppl import optimise
from hgp_ppl.optimise import minimise
from hgp_ppl.state import FitStats


def rosenbrock(x):
    return jnp.sum(100.0 * (x[1:] - x[:-1] ** 2) ** 2 + (1.0 - x[:-1]) ** 2)


rosenbrock_vg = jax.value_and_grad(rosenbrock)


def quadratic_vg(x, A, b):
    """0.5 (x - b)ᵀ A (x - b): minimised at b, with value 0."""
    return jax.value_and_grad(lambda v: 0.5 * (v - b) @ A @ (v - b))(x)


def start(n):
    x0 = np.full(n, -1.2)
    x0[1::2] = 1.0
    return x0


def test_a_convex_quadratic_is_minimised_at_its_known_minimiser():
    rng = np.random.default_rng(0)
    Q, _ = np.linalg.qr(rng.standard_normal((12, 12)))
    A = Q @ np.diag(np.geomspace(1.0, 100.0, 12)) @ Q.T  # condition number 100
    b = rng.standard_normal(12)
    result = minimise(quadratic_vg, np.zeros(12), args=(A, b), iterations=200, gtol=1e-10, tolerance=0.0)
    np.testing.assert_allclose(result.x, b, atol=1e-8)
    assert result.stats.converged and result.stats.iterations < 200
    assert result.stats.objective == pytest.approx(0.0, abs=1e-16)


@pytest.mark.parametrize("n", [2, 6])
def test_rosenbrock_reaches_its_minimum_at_one(n):
    result = minimise(rosenbrock_vg, start(n), iterations=500, gtol=1e-10, tolerance=0.0, memory=20)
    np.testing.assert_allclose(result.x, np.ones(n), atol=1e-7)
    assert result.stats.converged
    assert np.max(np.abs(np.asarray(rosenbrock_vg(jnp.asarray(result.x))[1]))) <= 1e-10  # the gtol it stopped on


def test_it_follows_scipys_lbfgsb_step_for_step():
    """Same algorithm as SciPy's L-BFGS-B (direction, Moré–Thuente line search,
    first step, stopping): the same iterates, up to rounding, on Rosenbrock."""
    n = 6
    f = jax.jit(rosenbrock_vg)
    seen = []

    def record(intermediate_result):
        seen.append(intermediate_result.fun)

    with jax.enable_x64(True):
        ref = scipy.optimize.minimize(lambda x: tuple(np.asarray(v, np.float64) for v in f(jnp.asarray(x))),
                                      start(n), jac=True, method="L-BFGS-B", callback=record,
                                      options={"maxiter": 500, "maxcor": 20, "gtol": 1e-8, "ftol": 1e-12})
    ours = minimise(rosenbrock_vg, start(n), iterations=500, gtol=1e-8, tolerance=1e-12, memory=20)
    assert ours.stats.iterations == ref.nit and ours.stats.converged == ref.success
    np.testing.assert_allclose(ours.history[:20], seen[:20], rtol=1e-10)  # before rounding drifts
    np.testing.assert_allclose(ours.x, ref.x, atol=1e-6)


def test_it_stops_on_the_relative_reduction_rule_and_says_converged():
    tol = 1e-4
    result = minimise(rosenbrock_vg, start(6), iterations=500, tolerance=tol, gtol=0.0, record_initial=True)
    h = result.history
    rule = (h[:-1] - h[1:]) / np.maximum(np.maximum(np.abs(h[:-1]), np.abs(h[1:])), 1.0)
    assert result.stats.converged and result.stats.iterations == len(h) - 1 < 500
    assert rule[-1] <= tol and np.all(rule[:-1] > tol)  # stopped at the first iteration that met it
    assert np.all(rule >= 0)  # every step decreases the objective (the line search's sufficient decrease)


def test_at_the_iteration_limit_it_stops_there_exactly_not_converged():
    result = minimise(rosenbrock_vg, start(6), iterations=7, tolerance=0.0, gtol=0.0, record_initial=True)
    assert result.stats.iterations == 7 and len(result.history) == 8
    assert not result.stats.converged
    x = start(6)
    assert result.history[0] == pytest.approx(np.sum(100 * (x[1:] - x[:-1] ** 2) ** 2 + (1 - x[:-1]) ** 2), rel=1e-15)


def test_scipys_defaults_apply_when_options_are_left_out():
    assert optimise.SCIPY_FTOL == pytest.approx(2.220446049250313e-09, rel=1e-15)
    assert (optimise.SCIPY_GTOL, optimise.SCIPY_MEMORY) == (1e-5, 10)
    ours = minimise(rosenbrock_vg, start(2), iterations=100)
    with jax.enable_x64(True):
        f = jax.jit(rosenbrock_vg)
        ref = scipy.optimize.minimize(lambda x: tuple(np.asarray(v, np.float64) for v in f(jnp.asarray(x))),
                                      start(2), jac=True, method="L-BFGS-B", options={"maxiter": 100})
    assert ours.stats.iterations == ref.nit
    np.testing.assert_allclose(ours.x, ref.x, rtol=1e-6)


def test_chunks_report_progress_and_change_nothing():
    kw = {"iterations": 30, "tolerance": 0.0, "gtol": 0.0, "record_initial": True, "memory": 20}
    calls = []
    chunked = minimise(rosenbrock_vg, start(6), chunk=7, callback=lambda i, f: calls.append((i, f)), **kw)
    whole = minimise(rosenbrock_vg, start(6), chunk=30, **kw)
    single = minimise(rosenbrock_vg, start(6), chunk=1, **kw)
    assert [i for i, _ in calls] == [7, 14, 21, 28, 30]  # every chunk, and the short last one
    assert [f for _, f in calls] == [chunked.history[i] for i, _ in calls]
    for other in (whole, single):
        np.testing.assert_array_equal(chunked.x, other.x)  # bit for bit
        np.testing.assert_array_equal(chunked.history, other.history)


def test_fit_stats_describe_the_run():
    result = minimise(rosenbrock_vg, start(6), iterations=400, gtol=1e-9, tolerance=0.0, memory=7,
                      record_initial=True)
    s = result.stats
    assert isinstance(s, FitStats)
    assert s.iterations == len(result.history) - 1 and s.objective == result.history[-1]
    assert s.converged and s.iterations < 400
    assert s.compile_seconds > 0.0 and s.fit_seconds > 0.0  # memory=7: a fresh compilation
    again = minimise(rosenbrock_vg, start(6), iterations=400, gtol=1e-9, tolerance=0.0, memory=7,
                     record_initial=True)
    assert again.stats.compile_seconds == 0.0  # the same objective and shapes: compiled once
    np.testing.assert_array_equal(again.x, result.x)
    assert set(s.to_json()) == {"iterations", "objective", "fit_seconds", "compile_seconds", "converged"}


def test_a_non_finite_objective_raises_naming_the_training():
    def vg(x):
        # Finite only for x[0] > 0.5; the minimum of the quadratic is at 0.
        return jax.value_and_grad(lambda v: jnp.sum(v**2) + jnp.where(v[0] > 0.5, 0.0, jnp.nan))(x)

    with pytest.raises(FloatingPointError, match=r"^my training diverged \(objective nan\) after \d+ iterations; "
                       r"try this$"):
        minimise(vg, np.full(3, 2.0), iterations=50, name_for_errors="my training", hint="; try this")
    with pytest.raises(FloatingPointError, match=r"after 0 iterations"):
        minimise(vg, np.zeros(3), iterations=50)


def test_one_blas_thread_restores_the_thread_count():
    controls = optimise._openblas_thread_controls()
    if sys.platform.startswith("linux"):
        with open("/proc/self/maps") as fh:
            mapped = any("openblas" in line.rsplit("/", 1)[-1].lower() for line in fh)
        assert bool(controls) == mapped  # every loaded OpenBLAS is found
    before = [get() for get, _ in controls]
    with optimise.one_blas_thread():
        assert all(get() == 1 for get, _ in controls)
    assert [get() for get, _ in controls] == before


def test_the_trainers_fill_their_stats(train_trials):
    from hgp_ppl.gpdm import GPDMConfig, fit_gpdm
    from hgp_ppl.training import FitConfig, fit

    config = FitConfig(iterations=4, inner_noise=2e-3)  # an objective no other test compiles
    trained = fit(train_trials, config=config, progress=False)
    s = trained.stats
    assert s.iterations == 4 == len(trained.objective) - 1 and s.objective == trained.objective[-1]
    assert not s.converged and s.compile_seconds > 0.0 and s.fit_seconds > 0.0
    # Another seed and length: the same compiled objective, another fit.
    other = fit(train_trials, config=dataclasses.replace(config, seed=3, iterations=2), progress=False)
    assert other.stats.compile_seconds == 0.0 and other.stats.iterations == 2
    assert other.objective[0] != trained.objective[0]  # another initial jitter
    gpdms = [fit_gpdm(t, GPDMConfig(iterations=3)) for t in train_trials]
    for g in gpdms:
        assert g.stats.iterations == 3 == len(g.objective) and g.stats.objective == g.objective[-1]
    # Both activities have 40 frames: the second GPDM reuses the first one's compilation.
    assert gpdms[1].stats.compile_seconds == 0.0


def test_the_written_out_gp_gradient_equals_differentiating_through_cholesky():
    from hgp_ppl.gp import log_marginal_likelihood
    from hgp_ppl.kernels import RBFBiasParams
    from hgp_ppl.training import gp_log_marginal_likelihood

    rng = np.random.default_rng(1)
    with jax.enable_x64(True):
        X, Y = jnp.asarray(rng.standard_normal((30, 2))), jnp.asarray(rng.standard_normal((30, 5)))
        p = RBFBiasParams(*jnp.log(jnp.array([1.3, 0.7, 0.1, 0.02])))
        ours = jax.value_and_grad(gp_log_marginal_likelihood, argnums=(0, 1, 2))(p, X, Y)
        autodiff = jax.value_and_grad(log_marginal_likelihood, argnums=(0, 1, 2))(p, X, Y)
    assert float(ours[0]) == float(autodiff[0])  # the same forward computation
    for a, b in zip(jax.tree.leaves(ours[1]), jax.tree.leaves(autodiff[1])):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-10)
