"""The float32 sine and cosine of forward kinematics (kinematics.sincos) against NumPy's float64."""

import jax
import jax.numpy as jnp
import numpy as np

from hgp_ppl.kinematics import sincos


def test_float32_sincos_is_within_1e_7_of_float64_over_50_radians():
    x = np.linspace(-50, 50, 400_001).astype(np.float32)
    s, c = jax.jit(sincos)(x)
    assert s.dtype == c.dtype == jnp.float32
    exact = x.astype(np.float64)
    assert np.max(np.abs(np.asarray(s, np.float64) - np.sin(exact))) < 1e-7
    assert np.max(np.abs(np.asarray(c, np.float64) - np.cos(exact))) < 1e-7


def test_quadrant_boundaries_and_known_values():
    x = np.asarray([0.0, np.pi / 2, np.pi, 3 * np.pi / 2, 2 * np.pi, -np.pi / 2, np.pi / 4, -3 * np.pi / 4],
                   np.float32)
    s, c = sincos(x)
    np.testing.assert_allclose(s, np.sin(x.astype(np.float64)), atol=2e-7)
    np.testing.assert_allclose(c, np.cos(x.astype(np.float64)), atol=2e-7)
    np.testing.assert_allclose(np.asarray(s) ** 2 + np.asarray(c) ** 2, 1.0, atol=3e-7)


def test_float64_uses_the_exact_functions():
    with jax.enable_x64(True):
        x = jnp.linspace(-10.0, 10.0, 1001, dtype=jnp.float64)
        s, c = sincos(x)
        assert s.dtype == jnp.float64
        np.testing.assert_allclose(np.asarray(s), np.sin(np.asarray(x)), rtol=0, atol=1e-15)
        np.testing.assert_allclose(np.asarray(c), np.cos(np.asarray(x)), rtol=0, atol=1e-15)
