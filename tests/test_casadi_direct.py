"""The direct baseline (CasADi + IPOPT, Hermite-Simpson): its model is the JAX model, and it
reproduces a reference optimum. Skipped without CasADi (pip install -e '.[direct]')."""

import numpy as np
import pytest

pytest.importorskip("casadi")

from landing_jax.baselines import casadi_direct  # noqa: E402

#: A reference state (z0 = 26.9 m, yaw turn) on which the reference extremal is also the direct
#: method's optimum: at N = 50 the costs differ by the discretisation error (order 4) only.
REFERENCE_INDEX = 2


def test_dynamics_and_cost_match_the_jax_model():
    assert casadi_direct.dynamics_mismatch(n=100, seed=0) < 1e-10


def test_direct_solve_reproduces_a_reference_optimum(reference):
    x0 = reference["x0"][REFERENCE_INDEX]
    ref_cost = float(reference["cost"][REFERENCE_INDEX])
    ref_tf = float(reference["tf"][REFERENCE_INDEX])
    # The t_f guess of the altitude fit, not the reference's: the test must not start at the answer.
    tf_guess = 1.395 + 2.697 * np.sqrt(x0[2])
    result = casadi_direct.solve_direct(x0, tf_guess, n_intervals=50)
    assert result.success, result.status
    assert result.x.shape == (51, 12) and result.u.shape == (51, 4)
    np.testing.assert_allclose(result.x[0], x0, atol=1e-9)
    np.testing.assert_allclose(result.x[-1, casadi_direct.TERMINAL_INDICES], 0.0, atol=1e-8)
    # Same extremal: costs and final times agree to the N = 50 discretisation error.
    assert abs(result.cost - ref_cost) / ref_cost < 1e-4
    assert abs(result.tf - ref_tf) / ref_tf < 1e-3


def test_initial_guesses_satisfy_the_boundary_conditions():
    x0 = np.array([1.0, -2.0, 30.0, 0.1, 0.2, -0.3, 0.2, -0.1, 0.5, 0.0, 0.0, 0.0])
    for guess in casadi_direct.DEFAULT_GUESSES:
        x, u, tf = casadi_direct.initial_guess(x0, 15.0, 10, guess)
        assert x.shape == (21, 12) and u.shape == (21, 4) and tf == 15.0
        np.testing.assert_allclose(x[0], x0, atol=1e-12)
        np.testing.assert_allclose(x[-1, casadi_direct.TERMINAL_INDICES], 0.0, atol=1e-12)
    with pytest.raises(ValueError):
        casadi_direct.initial_guess(x0, 15.0, 10, "spiral")
