"""The batched collocation solver: accuracy and order on an analytic problem, agreement with
scipy.integrate.solve_bvp on the quadrotor, free final time against the reference solutions, and
honest per-path statuses in a batch that mixes solvable and unsolvable problems."""

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import hamiltonian_along, lq_problem, observed_orders, reference_guess, simpson_cost, uniform_mesh

from landing_jax import Status
from landing_jax.bvp import CollocationSolver
from landing_jax.bvp import _kernel as staircase_kernel
from landing_jax.models import Quadrotor
from landing_jax.ocp import LandingArgs, PontryaginBVP

solve = eqx.filter_jit(lambda solver, bvp, tau, y, p, args: solver.solve(bvp, tau, y, p, args))


def _lq_fixed(n_nodes, x0, tf, solver):
    model = lq_problem()
    batch = x0.shape[0]
    tau = uniform_mesh(batch, n_nodes)
    y = jnp.zeros((batch, n_nodes, 2 * model.n_state))
    args = LandingArgs(jnp.asarray(x0), jnp.full(batch, tf))
    return solve(solver, PontryaginBVP(model, free_time=False), tau, y, jnp.zeros((batch, 0)), args)


# ---- the analytic problem ------------------------------------------------------------------


def test_fixed_time_error_falls_at_fourth_order_as_the_mesh_doubles():
    """Max nodal error against the closed form, N = 11, 21, 41, 81: observed order in (3.5, 4.5)."""
    model = lq_problem()
    x0, tf = np.array([[1.5, -0.8]]), 2.0
    # No mesh refinement: the order is that of the scheme on the given uniform meshes.
    solver = CollocationSolver(tol=1e-2, max_mesh_refinements=0, newton_tol_factor=1e-9)
    errors = []
    for n_nodes in (11, 21, 41, 81):
        sol = _lq_fixed(n_nodes, x0, tf, solver)
        assert bool(sol.success[0]), Status(int(sol.status[0])).name
        x, lam = model.exact_solution(x0[0], tf, np.asarray(sol.tau[0]) * tf)
        errors.append(np.max(np.abs(np.asarray(sol.y[0]) - np.concatenate([x, lam], 1))))
    orders = observed_orders(errors)
    assert np.all((orders > 3.5) & (orders < 4.5)), (errors, orders)


def test_without_the_error_estimate_a_solve_reports_newton_convergence_alone():
    """estimate_error=False (for continuation steps): the same Newton iterates, NaN error, and
    SUCCESS where the estimate would say TOLERANCE_NOT_MET; refinement then is refused."""
    x0, tf = np.array([[1.5, -0.8]]), 2.0
    strict = _lq_fixed(5, x0, tf, CollocationSolver(tol=1e-6, max_mesh_refinements=0))
    loose = _lq_fixed(5, x0, tf, CollocationSolver(tol=1e-6, max_mesh_refinements=0, estimate_error=False))
    assert int(strict.status[0]) == Status.TOLERANCE_NOT_MET  # 5 nodes cannot meet 1e-6
    assert int(loose.status[0]) == Status.SUCCESS and np.isnan(float(loose.error[0]))
    np.testing.assert_array_equal(np.asarray(loose.y), np.asarray(strict.y))
    with pytest.raises(ValueError, match="error estimate"):
        _lq_fixed(5, x0, tf, CollocationSolver(max_mesh_refinements=1, estimate_error=False))


def test_refinement_rounds_resolve_only_the_paths_above_tol():
    """11 nodes, tol 1e-4: two paths meet tol on the uniform mesh and keep round 0's solution;
    the third does not, and one round on a mesh that equidistributes its error brings it under
    tol. Each row is what it would be solved alone."""
    x0, tf, tol = np.array([[1.5, -0.8], [0.05, 0.02], [3.0, 2.0]]), 2.0, 1e-4
    uniform = _lq_fixed(11, x0, tf, CollocationSolver(tol=tol, max_mesh_refinements=0))
    refined = _lq_fixed(11, x0, tf, CollocationSolver(tol=tol, max_mesh_refinements=2))
    assert [int(s) for s in uniform.status] == [Status.SUCCESS, Status.SUCCESS, Status.TOLERANCE_NOT_MET]
    assert np.asarray(refined.success).all()
    np.testing.assert_array_equal(np.asarray(refined.mesh_refinements), [0, 0, 1])
    assert float(refined.error[2]) <= tol < float(uniform.error[2])
    np.testing.assert_array_equal(np.asarray(refined.y[:2]), np.asarray(uniform.y[:2]))
    alone = _lq_fixed(11, x0[2:], tf, CollocationSolver(tol=tol, max_mesh_refinements=2))
    np.testing.assert_allclose(np.asarray(refined.y[2]), np.asarray(alone.y[0]), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(refined.tau[2]), np.asarray(alone.tau[0]), rtol=0, atol=1e-12)


def test_the_answers_do_not_depend_on_the_batch_chunk():
    """The per-path pieces in chunks of 2 rows (5 rows: two chunks and a padded one) or of the
    whole batch: the same statuses, iterations and solutions; a bad chunk size is refused."""
    x0 = np.array([[1.5, -0.8], [0.05, 0.02], [3.0, 2.0], [np.nan, 0.0], [-2.0, 1.0]])
    whole = _lq_fixed(11, x0, 2.0, CollocationSolver(tol=1e-4, batch_chunk=None))
    chunked = _lq_fixed(11, x0, 2.0, CollocationSolver(tol=1e-4, batch_chunk=2))
    for name in ("status", "iterations", "jacobians", "mesh_refinements"):
        np.testing.assert_array_equal(np.asarray(getattr(chunked, name)), np.asarray(getattr(whole, name)))
    assert int(whole.status[3]) == Status.NONFINITE and np.asarray(whole.mesh_refinements).max() == 1
    ok = np.isfinite(x0[:, 0])
    np.testing.assert_allclose(np.asarray(chunked.y)[ok], np.asarray(whole.y)[ok], rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="batch chunk"):
        _lq_fixed(11, x0, 2.0, CollocationSolver(batch_chunk=0))


@pytest.mark.skipif(not staircase_kernel.available(), reason="the compiled kernels are not installed")
def test_the_compiled_staircase_kernels_give_the_lapack_path_s_answers():
    """Newton with the compiled factorisation and substitution (`staircase_kernel=True`) or
    the jnp/LAPACK ones: the same statuses, iterations and solutions to rounding."""
    x0 = np.array([[1.5, -0.8], [0.05, 0.02], [3.0, 2.0], [np.nan, 0.0], [-2.0, 1.0]])
    kernel = _lq_fixed(11, x0, 2.0, CollocationSolver(tol=1e-4, staircase_kernel=True))
    lapack = _lq_fixed(11, x0, 2.0, CollocationSolver(tol=1e-4, staircase_kernel=False))
    for name in ("status", "iterations", "jacobians", "mesh_refinements"):
        np.testing.assert_array_equal(np.asarray(getattr(kernel, name)), np.asarray(getattr(lapack, name)))
    ok = np.isfinite(x0[:, 0])
    assert np.all(np.asarray(kernel.success)[ok]) and int(kernel.status[3]) == Status.NONFINITE
    np.testing.assert_allclose(np.asarray(kernel.y)[ok], np.asarray(lapack.y)[ok], rtol=0, atol=1e-12)


def test_fixed_time_solution_and_cost_match_the_closed_form():
    """At tol 1e-6 on 41 nodes the whole interpolant and the cost are within 1e-6 of exact."""
    model = lq_problem()
    x0, tf = np.array([[1.0, 2.0], [-3.0, 0.5]]), 1.5
    sol = _lq_fixed(41, x0, tf, CollocationSolver(tol=1e-6))
    assert np.all(np.asarray(sol.success))
    t = np.linspace(0.0, 1.0, 333)
    values = np.asarray(sol.evaluate(t))
    pmp = PontryaginBVP(model, free_time=False).pmp
    for b in range(2):
        x, lam = model.exact_solution(x0[b], tf, t * tf)
        np.testing.assert_allclose(values[b], np.concatenate([x, lam], 1), atol=1e-6)
        cost = simpson_cost(pmp, sol.tau[b], sol.y[b], sol.f[b], tf)
        np.testing.assert_allclose(cost, model.exact_cost(x0[b], tf), rtol=1e-7)


def test_free_time_finds_the_analytic_final_time_and_zero_hamiltonian():
    """Warm-started at a wrong t_f, the free-time solve finds t_f* to 1e-6, and H = 0 along it."""
    model = lq_problem()
    x0 = np.array([[1.5, -0.8], [2.0, 0.4]])
    exact_tf = np.array([model.exact_free_final_time(x) for x in x0])
    guess = _lq_fixed(41, x0, 1.3, CollocationSolver(tol=1e-6))
    bvp = PontryaginBVP(model, free_time=True)
    sol = solve(CollocationSolver(tol=1e-6), bvp, guess.tau, guess.y, jnp.full((2, 1), 1.3),
                LandingArgs(jnp.asarray(x0), jnp.zeros(2)))
    assert np.all(np.asarray(sol.success))
    np.testing.assert_allclose(np.asarray(sol.p[:, 0]), exact_tf, rtol=1e-6)
    for b in range(2):
        h = hamiltonian_along(bvp.pmp, sol.y[b])
        np.testing.assert_allclose(h, 0.0, atol=1e-6)


# ---- the quadrotor ------------------------------------------------------------------------------


def test_fixed_time_quadrotor_landings_agree_with_scipy_solve_bvp():
    """Small landings from a straight-line, zero-costate guess: the solutions at tol 1e-5 agree
    with solve_bvp at tol 1e-8 to 1e-5 everywhere on [0, 1]."""
    from landing_jax.baselines.scipy_quadrotor import solve_fixed_time

    rng = np.random.default_rng(3)
    x0 = rng.uniform(-1.0, 1.0, size=(3, 12)) * np.array([1, 1, 0.5] + [0.5] * 3 + [0.2] * 3 + [0.2] * 3)
    x0[:, 2] += 1.5
    tf, n_nodes = 6.0, 121
    tau = np.linspace(0.0, 1.0, n_nodes)
    y = np.concatenate([x0[:, None] * (1 - tau[None, :, None]), np.zeros((3, n_nodes, 12))], -1)
    args = LandingArgs(jnp.asarray(x0), jnp.full(3, tf))
    sol = solve(CollocationSolver(tol=1e-5), PontryaginBVP(Quadrotor(), free_time=False),
                uniform_mesh(3, n_nodes), jnp.asarray(y), jnp.zeros((3, 0)), args)
    assert np.all(np.asarray(sol.success)), sol.status
    grid = np.linspace(0.0, 1.0, 401)
    ours = np.asarray(sol.evaluate(grid))
    for b in range(3):
        scipy_sol = solve_fixed_time(x0[b], tf, tau, y[b].T, tol=1e-8)
        assert scipy_sol.status in (0, 1)  # 1: node budget hit while refining to 1e-8
        np.testing.assert_allclose(ours[b], scipy_sol.sol.sol(grid).T, atol=1e-5)


def test_free_time_quadrotor_reproduces_the_reference_final_time_and_cost(reference):
    """Warm-started from reference optima (t_f guess 5% off), the free-time solve at tol 1e-3
    returns the references' t_f and cost, H is constant along the path, and H(t_f) = 0."""
    indices = [0, 5, 7, 9]
    x0, tf, y = reference_guess(reference, indices, 101)
    bvp = PontryaginBVP(Quadrotor(), free_time=True)
    solver = CollocationSolver(tol=1e-3, adapt_initial_mesh=True)
    sol = solve(solver, bvp, uniform_mesh(4, 101), jnp.asarray(y), jnp.asarray(1.05 * tf)[:, None],
                LandingArgs(jnp.asarray(x0), jnp.zeros(4)))
    assert np.all(np.asarray(sol.success)), sol.status
    tf_ours = np.asarray(sol.p[:, 0])
    # The references were solved at tol 1e-3: agreement is to their accuracy, not ours.
    np.testing.assert_allclose(tf_ours, tf, rtol=2e-3)
    for b in range(4):
        cost = simpson_cost(bvp.pmp, sol.tau[b], sol.y[b], sol.f[b], tf_ours[b])
        np.testing.assert_allclose(cost, reference["cost"][indices[b]], rtol=1e-3)
        h = hamiltonian_along(bvp.pmp, sol.y[b])
        assert abs(h[-1]) < 1e-4
        assert np.max(np.abs(h - h[-1])) < 1e-3


# ---- per-path statuses ----------------------------------------------------------------------


def test_a_mixed_batch_reports_each_path_honestly():
    """One batch: a solvable path, a NaN initial state, a singular zero guess for the free-time
    problem, and a path whose error cannot meet tol on its mesh. Only the first succeeds; no
    path with NaN or an over-tolerance error is marked converged."""
    model = lq_problem()
    n_nodes = 9
    x0 = np.array([[0.05, 0.02], [np.nan, 1.0], [0.0, 0.0], [30.0, -20.0]])
    tau = np.linspace(0.0, 1.0, n_nodes)
    y = np.zeros((4, n_nodes, 4))
    # Paths 0 and 3 start from the exact solution at t_f = 1, near the free-time one; path 2
    # from the zero path, where the Newton matrix has a zero t_f column.
    for b in (0, 3):
        x, lam = model.exact_solution(x0[b], 1.0, tau)
        y[b] = np.concatenate([x, lam], 1)
    solver = CollocationSolver(tol=1e-6, max_mesh_refinements=1)
    sol = solve(solver, PontryaginBVP(model, free_time=True), uniform_mesh(4, n_nodes), jnp.asarray(y),
                jnp.ones((4, 1)), LandingArgs(jnp.asarray(x0), jnp.zeros(4)))
    status = [Status(int(s)) for s in sol.status]
    assert status == [Status.SUCCESS, Status.NONFINITE, Status.SINGULAR_JACOBIAN, Status.TOLERANCE_NOT_MET]
    success = np.asarray(sol.success)
    assert not success[1:].any()
    error = np.asarray(sol.error)
    assert np.all(np.isfinite(error[success])) and np.all(error[success] <= 1e-6)
    assert np.all(np.isfinite(np.asarray(sol.y[success])))


@pytest.mark.parametrize("bad", ["y", "p", "tau"])
def test_shape_mismatches_are_rejected_before_tracing(bad):
    model = lq_problem()
    shapes = {"tau": (2, 9), "y": (2, 9, 4), "p": (2, 1)}
    shapes[bad] = shapes[bad][:-1] + (shapes[bad][-1] + 1,)
    with pytest.raises(ValueError, match="shape mismatch"):
        CollocationSolver().solve(PontryaginBVP(model, free_time=True), jnp.zeros(shapes["tau"]),
                                  jnp.zeros(shapes["y"]), jnp.zeros(shapes["p"]),
                                  LandingArgs(jnp.zeros((2, 2)), jnp.zeros(2)))
