"""Tests of the SciPy baseline: the generated canonical system and the solve_bvp wrappers."""

import numpy as np
import pytest

pytest.importorskip("scipy")

from landing_jax.baselines import scipy_quadrotor as sq  # noqa: E402

PARAMS = sq.DEFAULT_PARAMS


# --- an independent, hand-written model (the formulas of the paper, section 2.2) -------------


def _rotation(phi, theta, psi):
    sph, cph, sth, cth = np.sin(phi), np.cos(phi), np.sin(theta), np.cos(theta)
    sps, cps = np.sin(psi), np.cos(psi)
    return np.array(
        [
            [cth * cps, cth * sps, -sth],
            [sth * cps * sph - sps * cph, sth * sps * sph + cps * cph, cth * sph],
            [sth * cps * cph + sps * sph, sth * sps * cph - cps * sph, cth * cph],
        ]
    )


def _dynamics(x, u, params=PARAMS):
    """f(x, u) for one point, x (12,), u (4,)."""
    m, g, Jx, Jy, Jz = params
    v, eta, w = x[3:6], x[6:9], x[9:12]
    phi, theta, psi = eta
    R = _rotation(phi, theta, psi)
    tt, ct = np.tan(theta), np.cos(theta)
    K = np.array(
        [
            [1.0, np.sin(phi) * tt, np.cos(phi) * tt],
            [0.0, np.cos(phi), -np.sin(phi)],
            [0.0, np.sin(phi) / ct, np.cos(phi) / ct],
        ]
    )
    p_, q_, r_ = w
    S = np.array([[0.0, r_, -q_], [-r_, 0.0, p_], [q_, -p_, 0.0]])
    J = np.diag([Jx, Jy, Jz])
    Jinv = np.diag([1 / Jx, 1 / Jy, 1 / Jz])
    return np.concatenate(
        [
            R.T @ v,
            S @ v - R @ np.array([0.0, 0.0, g]) + np.array([0.0, 0.0, u[0] / m]),
            K @ w,
            Jinv @ S @ J @ w + Jinv @ u[1:],
        ]
    )


def _u_desired(params=PARAMS):
    m, g = params[:2]
    return np.array([m * g, 0.0, 0.0, 0.0])


def _u_star(lam, params=PARAMS):
    """T* = m g - lam_vz / (2 m), tau* = -J^{-1} lam_w / 2."""
    m, g, Jx, Jy, Jz = params
    return np.array(
        [m * g - lam[5] / (2 * m), -lam[9] / (2 * Jx), -lam[10] / (2 * Jy), -lam[11] / (2 * Jz)]
    )


def _hamiltonian(x, lam, u, params=PARAMS):
    du = u - _u_desired(params)
    return 1.0 + du @ du + lam @ _dynamics(x, u, params)


def _random_points(rng, n):
    """Random (24, n) points with |theta| well inside (-pi/2, pi/2)."""
    y = rng.normal(size=(24, n))
    y[6:9] = rng.uniform(-1.2, 1.2, size=(3, n))
    return y


def _central_difference(fun, y, h=1e-6):
    """d fun / d y at one point y (24,) by central differences, shape (out, 24)."""
    cols = []
    for j in range(y.shape[0]):
        e = np.zeros_like(y)
        e[j] = h * max(1.0, abs(y[j]))
        cols.append((fun(y + e) - fun(y - e)) / (2 * e[j]))
    return np.stack(cols, axis=-1)


# --- the generated canonical system ------------------------------------------------------------


def test_jacobian_matches_finite_differences():
    rng = np.random.default_rng(0)
    y = _random_points(rng, 6)
    jac = sq.canonical_jacobian(y, PARAMS)
    assert jac.shape == (24, 24, 6)
    for k in range(y.shape[1]):
        fd = _central_difference(lambda z: sq.canonical_rhs(z, PARAMS), y[:, k])
        np.testing.assert_allclose(jac[:, :, k], fd, rtol=1e-6, atol=1e-6 * np.abs(fd).max())


def test_state_equation_and_control_match_model():
    rng = np.random.default_rng(1)
    y = _random_points(rng, 5)
    F = sq.canonical_rhs(y, PARAMS)
    u = sq.optimal_control(y, PARAMS)
    assert F.shape == (24, 5) and u.shape == (4, 5)
    for k in range(y.shape[1]):
        x, lam = y[:12, k], y[12:, k]
        np.testing.assert_allclose(u[:, k], _u_star(lam), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(F[:12, k], _dynamics(x, _u_star(lam)), rtol=1e-10, atol=1e-10)


def test_hamiltonian_running_cost_and_minimality():
    rng = np.random.default_rng(2)
    y = _random_points(rng, 5)
    H = sq.hamiltonian(y, PARAMS)
    L = sq.running_cost(y, PARAMS)
    assert H.shape == (5,) and L.shape == (5,)
    for k in range(y.shape[1]):
        x, lam = y[:12, k], y[12:, k]
        u = _u_star(lam)
        du = u - _u_desired()
        np.testing.assert_allclose(H[k], _hamiltonian(x, lam, u), rtol=1e-12)
        np.testing.assert_allclose(L[k], 1.0 + du @ du, rtol=1e-12)
        # u* is a stationary point (a minimum: H is 1 + |u|^2 + linear in u) of H in u.
        dH_du = _central_difference(lambda v: np.array([_hamiltonian(x, lam, v)]), u)
        np.testing.assert_allclose(dH_du, 0.0, atol=1e-6)


def test_costate_equation_is_minus_dH_dx():
    rng = np.random.default_rng(3)
    y = _random_points(rng, 4)
    F = sq.canonical_rhs(y, PARAMS)
    for k in range(y.shape[1]):
        x, lam = y[:12, k], y[12:, k]
        u = _u_star(lam)
        dH_dx = _central_difference(lambda z: np.array([_hamiltonian(z, lam, u)]), x)[0]
        np.testing.assert_allclose(F[12:, k], -dH_dx, rtol=1e-6, atol=1e-7)


def test_hamiltonian_gradient_used_by_bc_jac():
    rng = np.random.default_rng(4)
    y = _random_points(rng, 3)
    grad = sq._hamiltonian_gradient(y, PARAMS)
    for k in range(y.shape[1]):
        fd = _central_difference(lambda z: np.atleast_1d(sq.hamiltonian(z, PARAMS)), y[:, k])[0]
        np.testing.assert_allclose(grad[:, k], fd, rtol=1e-6, atol=1e-7)


def test_cost_of_a_hovering_path():
    # Hovering at the origin with zero costate: L = 1, so the cost is t_f.
    tau = np.linspace(0.0, 1.0, 11)
    assert sq.cost(tau, np.zeros((24, 11)), 7.5) == pytest.approx(7.5)


# --- against the reference solutions -----------------------------------------------------------

PATHS = (5, 14, 13)  # a long (t_f = 22.3), a high-altitude (z0 = 92 m) and a short (t_f = 7.8) reference


def _reference_path(reference, i):
    return np.concatenate([reference["x"][i].T, reference["lam"][i].T])


def test_reference_hamiltonian_vanishes(reference):
    for i in range(reference["tf"].shape[0]):
        y = _reference_path(reference, i)
        H = sq.hamiltonian(y, PARAMS)
        assert abs(H[-1]) < 1e-3
        assert np.abs(H).max() < 1e-3  # autonomous problem: H is constant along the path


def test_reference_cost_by_simpson(reference):
    for i in PATHS:
        y = _reference_path(reference, i)
        c = sq.cost(reference["tau"], y, reference["tf"][i])
        assert c == pytest.approx(reference["cost"][i], rel=1e-4)


@pytest.mark.parametrize("i", PATHS)
def test_fixed_time_reproduces_reference(reference, i):
    y_ref = _reference_path(reference, i)
    tau = reference["tau"]
    res = sq.solve_fixed_time(reference["x0"][i], reference["tf"][i], tau, y_ref)
    assert res.success, res.message
    assert res.y.shape == (24, res.tau.shape[0])
    scale = 1.0 + np.abs(y_ref).max(axis=1, keepdims=True)
    assert np.max(np.abs(res.sol.sol(tau) - y_ref) / scale) < 1e-3
    np.testing.assert_allclose(res.y[:12, 0], reference["x0"][i], atol=1e-9)
    assert res.cost == pytest.approx(reference["cost"][i], rel=1e-3)


@pytest.mark.parametrize("condition", ["hamiltonian", "scaled"])
@pytest.mark.parametrize("i", PATHS)
def test_free_time_reproduces_reference(reference, i, condition):
    y_ref = _reference_path(reference, i)
    tf_ref = reference["tf"][i]
    res = sq.solve_free_time(
        reference["x0"][i], 1.03 * tf_ref, reference["tau"], y_ref, free_time_condition=condition
    )
    assert res.success, res.message
    assert res.tf == pytest.approx(tf_ref, rel=1e-3)
    assert res.cost == pytest.approx(reference["cost"][i], rel=1e-3)
    assert abs(sq.hamiltonian(res.y[:, -1], PARAMS)) < 1e-3


def test_space_marching_reaches_reference(reference):
    i = 13  # low altitude (z0 = 6.5 m): a short march suffices
    res = sq.space_marching(reference["x0"][i], tf_guess=12.0, K=5)
    assert res.success, res.failure
    assert res.failure is None and res.failed_step is None
    assert res.n_solves == 6
    assert res.result.tf == pytest.approx(reference["tf"][i], rel=1e-3)
    assert res.result.cost == pytest.approx(reference["cost"][i], rel=1e-3)


def test_space_marching_reports_the_failing_stage(reference):
    i = int(np.argmax(reference["x0"][:, 2]))  # z0 = 99 m in one step from the zero path
    res = sq.space_marching(reference["x0"][i], K=1, max_nodes=300)
    assert not res.success
    assert res.failed_step == 1 and res.n_solves == 1 and res.fixed is None
    assert res.failure.startswith("fixed-time step 1/1")


def test_invalid_arguments():
    tau = np.linspace(0.0, 1.0, 5)
    with pytest.raises(ValueError):
        sq.solve_fixed_time(np.zeros(12), 1.0, tau, np.zeros((24, 4)))
    with pytest.raises(ValueError):
        sq.solve_free_time(np.zeros(12), 1.0, tau, np.zeros((24, 5)), free_time_condition="x")
