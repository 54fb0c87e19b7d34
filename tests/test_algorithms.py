"""The paper's Algorithms 1-3 (`landing_jax.continuation.algorithm_1/2/3`) on small batches.

Alg. 1 in the H(1) = 0 form fails at the singular starting point (the origin with zero costate
is an equilibrium of the canonical system); Alg. 2 on the analytic problem finds the exact t_f*,
reports a converged negative t_f as a failure and keeps a broken path from its batch-mates;
Alg. 3 with a few geometric steps solves low-altitude reference states and finds their t_f.
Three compiled programs by default (about 3 minutes on 2 CPU cores, nearly all of it
compiling); `-m slow` adds Alg. 1 on the quadrotor."""

import jax.numpy as jnp
import numpy as np
import pytest
from helpers import lq_problem

from landing_jax import Status
from landing_jax.bvp import CollocationSolver
from landing_jax.continuation import algorithm_1, algorithm_2, algorithm_3
from landing_jax.models import Quadrotor

N_NODES = 41


def _names(status):
    return [Status(int(s)).name for s in np.asarray(status)]


@pytest.mark.parametrize("problem", ["lq", pytest.param("quadrotor", marks=pytest.mark.slow)])
def test_algorithm_1_with_h_equals_zero_is_singular_at_the_first_jacobian(problem, request):
    """From the trivial path (ending at the origin with zero costate, an equilibrium of the
    canonical system) the Newton matrix has a zero row for H(1) = 0: every path fails with
    SINGULAR_JACOBIAN after one factorisation and no Newton step. The same mechanism on the
    analytic problem (fast) and on the quadrotor (`-m slow`: about 70 s of compiling)."""
    if problem == "lq":
        model, x0 = lq_problem(), jnp.array([[1.0, 2.0], [-3.0, 0.5]])
    else:
        model, x0 = Quadrotor(), jnp.asarray(request.getfixturevalue("reference")["x0"][[0, 1]])
    sol = algorithm_1(CollocationSolver(tol=1e-3), model, x0, jnp.array([8.0, 20.0]), N_NODES,
                      "hamiltonian")
    assert _names(sol.status) == ["SINGULAR_JACOBIAN"] * 2
    assert not np.asarray(sol.success).any()
    np.testing.assert_array_equal(np.asarray(sol.iterations), 0)
    np.testing.assert_array_equal(np.asarray(sol.jacobians), 1)


def test_algorithm_2_on_the_analytic_problem_is_strict_and_masks_failed_warm_starts():
    """x' = u, L = 1 + |x|^2 + |u|^2: from t_f guesses 0.5 t_f* and 2 t_f* the fixed-time warm
    start leads to the exact t_f*; from -t_f* the free-time solve converges to t_f = -t_f*
    (H = 0 there too), which must be a failure; a NaN row fails alone without a free solve."""
    model = lq_problem()
    x0 = np.array([[1.0, 2.0], [-3.0, 0.5], [2.0, -1.0], [0.5, 0.5]])
    exact = np.array([model.exact_free_final_time(x) for x in x0])
    guess = exact * np.array([0.5, 2.0, -1.0, 1.0])
    x0[3, 1] = np.nan
    solver = CollocationSolver(tol=1e-5)
    fixed, free = algorithm_2(solver, model, jnp.asarray(x0), jnp.asarray(guess), N_NODES)
    assert _names(fixed.status)[:3] == ["SUCCESS"] * 3
    assert _names(fixed.status)[3] == "NONFINITE"
    names = _names(free.status)
    assert names == ["SUCCESS", "SUCCESS", "NEGATIVE_FINAL_TIME", "CONTINUATION_FAILED"], names
    assert list(np.asarray(free.success)) == [True, True, False, False]
    tf = np.asarray(free.p[:, 0])
    np.testing.assert_allclose(tf[:2], exact[:2], rtol=1e-5)
    assert tf[2] < 0  # the converged (rejected) root
    assert np.asarray(free.iterations)[3] == 0  # the masked path was not solved


def test_algorithm_3_geometric_solves_low_altitude_states_and_finds_the_reference_tf(reference):
    """Four reference states at z0 of 6-8 m (t_f* 7.8-9.2 s), 8 geometric steps from s = 0.01,
    t_f guess 10: every march reaches x0 and the free-time solve finds the reference t_f.
    A second t_f guess (24, as in the paper) reuses the compiled program; whatever succeeds
    from it is the same extremal, and a success always has t_f > 0."""
    rows = np.argsort(reference["x0"][:, 2])[:4]
    x0, ref_tf = jnp.asarray(reference["x0"][rows]), reference["tf"][rows]
    assert np.all(reference["x0"][rows, 2] < 10.0)
    solver, model = CollocationSolver(tol=1e-2), Quadrotor()
    march, free = algorithm_3(solver, model, x0, jnp.full(4, 10.0), 8, N_NODES, "geometric",
                              march_start=1e-2)
    assert np.asarray(march.reached).all(), _names(march.failed_status)
    np.testing.assert_array_equal(np.asarray(march.failed_step), -1)
    np.testing.assert_array_equal(np.asarray(march.steps), 8)
    assert np.asarray(free.success).all(), _names(free.status)
    np.testing.assert_allclose(np.asarray(free.p[:, 0]), ref_tf, rtol=1e-3)
    np.testing.assert_allclose(np.asarray(free.y[:, 0, :12]), np.asarray(x0), atol=1e-8)

    march24, free24 = algorithm_3(solver, model, x0, jnp.full(4, 24.0), 8, N_NODES, "geometric",
                                  march_start=1e-2)
    ok = np.asarray(free24.success)
    assert ok.sum() >= 2, _names(free24.status)
    np.testing.assert_allclose(np.asarray(free24.p[ok, 0]), ref_tf[ok], rtol=1e-3)
    failed = ~np.asarray(march24.reached)
    assert all(n == "CONTINUATION_FAILED" for n in np.array(_names(free24.status))[failed])


def test_bad_arguments_raise_before_compiling():
    x0 = jnp.zeros((3, 12))
    with pytest.raises(ValueError, match="tf_guess"):
        algorithm_1(CollocationSolver(), Quadrotor(), x0, jnp.zeros(2), N_NODES)
    with pytest.raises(ValueError, match="schedule"):
        algorithm_3(CollocationSolver(), Quadrotor(), x0, jnp.zeros(3), 4, N_NODES, "linear")
    with pytest.raises(ValueError, match="guess"):
        algorithm_2(CollocationSolver(), Quadrotor(), x0, jnp.zeros(3), N_NODES, guess="ones")
