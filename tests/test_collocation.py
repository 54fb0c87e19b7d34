"""The collocation building blocks: staircase LU, the block Newton matrix, the Hermite interpolant."""

import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import DampedPendulum

from landing_jax.bvp import JacobianBlocks, hermite_evaluate, jacobian, residual
from landing_jax.bvp import _kernel as staircase_kernel
from landing_jax.bvp import staircase_factor as factor
from landing_jax.bvp import staircase_solve as solve
from landing_jax.bvp._staircase import factor_collocation
from landing_jax.models import LQLanding
from landing_jax.ocp import LandingArgs, PontryaginBVP

# ---- staircase LU ---------------------------------------------------------------------------


def _random_blocks(rng, n_nodes, m, q_a) -> JacobianBlocks:
    """Random staircase blocks shaped like a collocation matrix (the trapezoidal rule for
    y' = A_i y with random A_i, so the matrix is well conditioned), with the rows of each interval
    shuffled so that partial pivoting has to pick rows, and random boundary rows."""
    h, eye = 1.0 / (n_nodes - 1), np.eye(m)
    a = rng.normal(size=(n_nodes - 1, m, m))
    perm = np.stack([rng.permutation(m) for _ in range(n_nodes - 1)])[:, :, None]
    return JacobianBlocks(
        bc_left=jnp.asarray(rng.normal(size=(q_a, m))),
        left=jnp.asarray(np.take_along_axis(-eye - 0.5 * h * a, perm, axis=1)),
        right=jnp.asarray(np.take_along_axis(eye - 0.5 * h * a, perm, axis=1)),
        bc_right=jnp.asarray(rng.normal(size=(m - q_a, m))),
    )


def _assemble(blocks: JacobianBlocks) -> np.ndarray:
    """The dense (N m) x (N m) matrix of the staircase system, unknowns (z_0, ..., z_{N-1})."""
    q_a, m = blocks.bc_left.shape
    n_int = blocks.left.shape[0]
    dense = np.zeros(((n_int + 1) * m, (n_int + 1) * m))
    dense[:q_a, :m] = blocks.bc_left
    for i in range(n_int):
        rows = slice(q_a + i * m, q_a + (i + 1) * m)
        dense[rows, i * m : (i + 1) * m] = blocks.left[i]
        dense[rows, (i + 1) * m : (i + 2) * m] = blocks.right[i]
    dense[q_a + n_int * m :, n_int * m :] = blocks.bc_right
    return dense


@pytest.mark.parametrize("n_nodes, m, q_a", [(3, 4, 1), (6, 5, 3), (11, 7, 2), (24, 6, 5), (41, 8, 3)])
def test_staircase_lu_solves_like_a_dense_solve(rng, n_nodes, m, q_a):
    """factor + solve on random blocks (q_a != q_b) give the dense solution to 1e-10."""
    blocks = _random_blocks(rng, n_nodes, m, q_a)
    b_left = rng.normal(size=q_a)
    b_interior = rng.normal(size=(n_nodes - 1, m))
    b_right = rng.normal(size=m - q_a)
    lu = factor(blocks)
    z = np.asarray(solve(lu, jnp.asarray(b_left), jnp.asarray(b_interior), jnp.asarray(b_right)))
    dense = _assemble(blocks)
    expected = np.linalg.solve(dense, np.concatenate([b_left, b_interior.ravel(), b_right]))
    assert z.shape == (n_nodes, m)
    assert np.linalg.cond(dense) < 1e5  # so that 1e-10 is a fair demand on both solves
    np.testing.assert_allclose(z.ravel(), expected, rtol=0, atol=1e-10 * np.abs(expected).max())
    assert float(lu.min_pivot_ratio()) > 1e-6  # random matrices are far from singular


def test_one_factorisation_serves_many_right_hand_sides(rng):
    """A StaircaseLU is reusable (chord Newton): solving for the columns of I gives the inverse."""
    blocks = _random_blocks(rng, 4, 3, 2)
    lu = factor(blocks)
    n = 4 * 3
    columns = jax.jit(jax.vmap(lambda e: solve(lu, e[:2], e[2:-1].reshape(3, 3), e[-1:])))(jnp.eye(n))
    inverse = np.asarray(columns).reshape(n, n).T
    np.testing.assert_allclose(inverse @ _assemble(blocks), np.eye(n), atol=1e-10)


@pytest.mark.parametrize("node", [0, 3, 5])
def test_a_zero_column_gives_a_zero_pivot(rng, node):
    """A matrix with a zero column (here: one unknown of z_node) is singular, and the
    factorisation says so: min_pivot_ratio() == 0."""
    n_nodes, m, q_a, column = 6, 5, 2, 3
    blocks = _random_blocks(rng, n_nodes, m, q_a)
    bc_left, left, right, bc_right = blocks.bc_left, blocks.left, blocks.right, blocks.bc_right
    if node == 0:
        bc_left = bc_left.at[:, column].set(0.0)
    else:
        right = right.at[node - 1, :, column].set(0.0)
    if node == n_nodes - 1:
        bc_right = bc_right.at[:, column].set(0.0)
    else:
        left = left.at[node, :, column].set(0.0)
    singular = JacobianBlocks(bc_left, left, right, bc_right)
    assert np.linalg.matrix_rank(_assemble(singular)) < n_nodes * m
    assert float(factor(singular).min_pivot_ratio()) == 0.0


# ---- the compiled kernels --------------------------------------------------------------------


def test_the_kernels_are_installed_where_a_compiler_is():
    """`pip install` compiles them (hatch_build.py) when a C++ compiler is on PATH."""
    if shutil.which("c++") is None and shutil.which("g++") is None:
        pytest.skip("no C++ compiler: the package installs without the kernels")
    assert staircase_kernel.available()


@pytest.mark.skipif(not staircase_kernel.available(), reason="the compiled kernels are not installed")
@pytest.mark.parametrize("dtype, atol", [(jnp.float64, 1e-12), (jnp.float32, 2e-4)])
@pytest.mark.parametrize("n_nodes, m, q_a", [(3, 4, 1), (11, 7, 2), (41, 8, 5)])
def test_the_kernels_factorise_and_solve_like_the_lapack_path(rng, dtype, atol, n_nodes, m, q_a):
    """Under two vmaps (3 x 2 systems, the batch axes the kernels loop over): the same pivots
    and factors, and the same solutions, either factorisation with either substitution."""
    systems = [[_random_blocks(rng, n_nodes, m, q_a) for _ in range(2)] for _ in range(3)]
    blocks = jax.tree.map(lambda *a: jnp.asarray(np.stack(a), dtype), *[jax.tree.map(
        lambda *a: np.stack(a), *row) for row in systems])
    b = [jnp.asarray(rng.normal(size=(3, 2) + s), dtype) for s in ((q_a,), (n_nodes - 1, m), (m - q_a,))]
    vmap2 = lambda f: jax.vmap(jax.vmap(f))
    plain = vmap2(factor)(blocks)
    compiled = vmap2(lambda bl: factor(bl, kernel=True))(blocks)
    np.testing.assert_array_equal(np.asarray(compiled.panel_perm), np.asarray(plain.panel_perm))
    np.testing.assert_array_equal(np.asarray(compiled.final_perm), np.asarray(plain.final_perm))
    for name in ("panel_lu", "upper_right", "final_lu"):
        np.testing.assert_allclose(np.asarray(getattr(compiled, name)), np.asarray(getattr(plain, name)),
                                   rtol=0, atol=atol)
    expected = vmap2(solve)(plain, *b)
    for lu in (plain, compiled):
        z = vmap2(lambda lu, *r: solve(lu, *r, kernel=True))(lu, *b)
        assert z.dtype == dtype
        np.testing.assert_allclose(np.asarray(z), np.asarray(expected), rtol=0,
                                   atol=atol * float(jnp.abs(expected).max()))


@pytest.mark.skipif(not staircase_kernel.available(), reason="the compiled kernels are not installed")
def test_the_kernel_reports_a_singular_matrix_as_a_zero_pivot(rng):
    blocks = _random_blocks(rng, 6, 5, 2)
    singular = JacobianBlocks(blocks.bc_left, blocks.left.at[3, :, 1].set(0.0),
                              blocks.right.at[2, :, 1].set(0.0), blocks.bc_right)
    assert float(factor(singular, kernel=True).min_pivot_ratio()) == 0.0


# ---- the collocation Newton matrix ---------------------------------------------------------------


def _lq_free_time_case(rng):
    bvp = PontryaginBVP(LQLanding(dim=3, n_constrained=1, weight=0.7), free_time=True)
    y = rng.normal(size=(7, 6))
    return bvp, y, LandingArgs(jnp.asarray(rng.normal(size=3)), jnp.asarray(1.0))


def _pendulum_free_time_case(rng):
    bvp = PontryaginBVP(DampedPendulum(), free_time=True, free_time_condition="scaled_hamiltonian")
    y = rng.normal(size=(7, 4))
    return bvp, y, LandingArgs(jnp.asarray(rng.normal(size=2)), jnp.asarray(1.0))


@pytest.mark.parametrize("case", [_lq_free_time_case, _pendulum_free_time_case], ids=["lq", "pendulum"])
def test_collocation_jacobian_equals_jacfwd_of_the_residual(rng, case):
    """The block Newton matrix (exact midpoint Jacobians) is the derivative of the residual
    (bc_left, interior, bc_right) with respect to the node values and the parameter t_f, on a
    non-uniform mesh at a point that is not a solution. LQLanding tests the t_f column; the
    nonlinear pendulum tests the chain rule through the midpoints, where its Jacobian differs
    from the nodes'."""
    bvp, y, args = case(rng)
    n_nodes, n = y.shape
    tau = jnp.asarray(np.sort(np.concatenate([[0.0, 1.0], rng.uniform(0.05, 0.95, n_nodes - 2)])))
    y, p = jnp.asarray(y), jnp.asarray([1.7])

    def flat_residual(y_flat, p):
        res = residual(bvp, tau, y_flat.reshape(n_nodes, n), p, args)
        return jnp.concatenate([res.bc_left, res.interior.ravel(), res.bc_right])

    jac_y, jac_p = jax.jit(jax.jacfwd(flat_residual, argnums=(0, 1)))(y.ravel(), p)
    jac_y, jac_p = np.asarray(jac_y), np.asarray(jac_p)
    blocks = jax.jit(
        lambda y, p: jacobian(bvp, tau, y, p, args, residual(bvp, tau, y, p, args), exact_midpoint=True)
    )(y, p)
    q_a, m = blocks.bc_left.shape
    assert (q_a, m) == (bvp.n_left, n + 1)
    scale = np.abs(jac_y).max()

    def close(actual, expected):
        np.testing.assert_allclose(np.asarray(actual), expected, rtol=1e-12, atol=1e-12 * scale)

    close(blocks.bc_left[:, :n], jac_y[:q_a, :n])
    close(blocks.bc_left[:, n:], jac_p[:q_a])
    for i in range(n_nodes - 1):
        rows = slice(q_a + i * n, q_a + (i + 1) * n)
        close(blocks.left[i, :n, :n], jac_y[rows, i * n : (i + 1) * n])
        close(blocks.right[i, :n, :n], jac_y[rows, (i + 1) * n : (i + 2) * n])
        # p is carried by every node; the interval's dependence on it sits in the left block.
        close(blocks.left[i, :n, n:] + blocks.right[i, :n, n:], jac_p[rows])
        # ... and the last n_p rows of each interval say p_{i+1} - p_i = 0.
        close(blocks.left[i, n:], np.concatenate([np.zeros((1, n)), -np.eye(1)], axis=1))
        close(blocks.right[i, n:], np.concatenate([np.zeros((1, n)), np.eye(1)], axis=1))
    last = q_a + (n_nodes - 1) * n
    close(blocks.bc_right[:, :n], jac_y[last:, (n_nodes - 1) * n :])
    close(blocks.bc_right[:, n:], jac_p[last:])
    assert np.abs(jac_p).max() > 0.1  # the parameter column is really exercised


@pytest.mark.skipif(not staircase_kernel.available(), reason="the compiled kernels are not installed")
@pytest.mark.parametrize("case", [_lq_free_time_case, _pendulum_free_time_case], ids=["lq", "pendulum"])
@pytest.mark.parametrize("free_time", [True, False])
def test_the_kernel_builds_the_averaged_midpoint_matrix_it_factorises(rng, case, free_time):
    """`factor_collocation` (blocks built inside the kernel from the node Jacobians) gives the
    factors of `jacobian(..., exact_midpoint=False)` on a non-uniform mesh, with and without
    the t_f column, batched."""
    rows = [case(rng) for _ in range(3)]
    bvp = rows[0][0] if free_time else PontryaginBVP(rows[0][0].pmp.ocp, free_time=False)
    n_nodes, n = rows[0][1].shape
    tau = jnp.asarray(np.stack([np.sort(np.concatenate([[0.0, 1.0], rng.uniform(0.05, 0.95, n_nodes - 2)]))
                                for _ in rows]))
    y = jnp.asarray(np.stack([r[1] for r in rows]))
    p = jnp.full((3, bvp.n_params), 1.7)
    args = jax.tree.map(lambda *a: jnp.stack(a), *[r[2] for r in rows])

    def plain(tau, y, p, args):
        return factor(jacobian(bvp, tau, y, p, args, residual(bvp, tau, y, p, args), exact_midpoint=False))

    expected = jax.jit(jax.vmap(plain))(tau, y, p, args)
    fused = jax.jit(jax.vmap(lambda *a: factor_collocation(bvp, *a)))(tau, y, p, args)
    np.testing.assert_array_equal(np.asarray(fused.panel_perm), np.asarray(expected.panel_perm))
    for name in ("panel_lu", "upper_right", "final_lu"):
        a, b = np.asarray(getattr(fused, name)), np.asarray(getattr(expected, name))
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * np.abs(b).max())


# ---- the Hermite interpolant ------------------------------------------------------------------


def test_hermite_interpolant_reproduces_a_cubic_exactly(rng):
    """With y_i, f_i taken from a cubic polynomial, S(t) and S'(t) equal it and its derivative."""
    tau = np.sort(np.concatenate([[0.0, 1.0], rng.uniform(0.0, 1.0, 5)]))
    coefficients = rng.normal(size=(4, 3))  # three components, cubic in t

    def poly(t):
        return np.stack([np.polyval(c, t) for c in coefficients.T], axis=-1)

    def dpoly(t):
        return np.stack([np.polyval(np.polyder(c), t) for c in coefficients.T], axis=-1)

    t = np.concatenate([rng.uniform(0.0, 1.0, 40), tau])
    value, slope = hermite_evaluate(jnp.asarray(tau), jnp.asarray(poly(tau)), jnp.asarray(dpoly(tau)), jnp.asarray(t))
    np.testing.assert_allclose(value, poly(t), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(slope, dpoly(t), rtol=1e-10, atol=1e-10)


def test_hermite_interpolant_matches_values_and_slopes_at_the_nodes(rng):
    """For arbitrary data, S(tau_i) = y_i and S'(tau_i) = f_i at every node, the last included."""
    tau = np.sort(np.concatenate([[0.0, 1.0], rng.uniform(0.0, 1.0, 6)]))
    y, f = rng.normal(size=(8, 2)), rng.normal(size=(8, 2))
    value, slope = hermite_evaluate(jnp.asarray(tau), jnp.asarray(y), jnp.asarray(f), jnp.asarray(tau))
    np.testing.assert_allclose(value, y, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(slope, f, rtol=1e-10, atol=1e-10)
