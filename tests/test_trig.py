"""The quadrotor's sin and cos (`landing_jax.models._trig.sincos`): polynomials that XLA
vectorises, within about an ulp of libm, with exact derivatives of every order."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from landing_jax.models._trig import sincos


def _ulps(got, want):
    return np.abs(np.asarray(got) - want) / np.spacing(np.abs(want))


@pytest.mark.parametrize("limit, ulps", [(np.pi / 4, 1.0), (4.0, 1.0), (100.0, 1.0), (1e4, 2.0)])
def test_sin_and_cos_are_within_an_ulp_or_two_of_libm(limit, ulps):
    x = np.random.default_rng(7).uniform(-limit, limit, 100_000)
    s, c = jax.jit(sincos)(jnp.asarray(x, jnp.float64))
    assert s.dtype == c.dtype == jnp.float64
    assert _ulps(s, np.sin(x)).max() <= ulps
    assert _ulps(c, np.cos(x)).max() <= ulps


def test_multiples_of_a_quarter_turn_zero_and_non_finite_angles_are_as_libm_gives_them():
    x = np.array([0.0, -0.0, np.pi / 2, -np.pi / 2, np.pi, 2 * np.pi, -3 * np.pi, np.inf, -np.inf, np.nan])
    s, c = (np.asarray(a) for a in jax.jit(sincos)(jnp.asarray(x)))
    with np.errstate(invalid="ignore"):
        np.testing.assert_allclose(s, np.sin(x), rtol=0, atol=4e-16)
        np.testing.assert_allclose(c, np.cos(x), rtol=0, atol=4e-16)
    assert np.signbit(s[1])  # sin(-0) = -0


def test_the_derivatives_of_every_order_are_cos_and_minus_sin():
    x = jnp.linspace(-7.0, 7.0, 57, dtype=jnp.float64)
    sin = lambda x: sincos(x)[0]
    d1 = jax.vmap(jax.grad(sin))(x)
    d2 = jax.vmap(jax.grad(jax.grad(sin)))(x)
    d3 = jax.vmap(jax.jacfwd(jax.grad(jax.grad(sin))))(x)
    xn = np.asarray(x)
    np.testing.assert_allclose(d1, np.cos(xn), rtol=0, atol=4e-16)
    np.testing.assert_allclose(d2, -np.sin(xn), rtol=0, atol=4e-16)
    np.testing.assert_allclose(d3, -np.cos(xn), rtol=0, atol=4e-16)


def test_float32_angles_use_jnp_sin_and_cos():
    x = jnp.linspace(-3.0, 3.0, 11, dtype=jnp.float32)
    s, c = sincos(x)
    assert s.dtype == c.dtype == jnp.float32
    np.testing.assert_array_equal(s, jnp.sin(x))
    np.testing.assert_array_equal(c, jnp.cos(x))
