"""Pontryagin's minimum principle derived by autodiff: costate equation, optimal control,
transversality and the canonical Jacobian, checked against the paper's hand derivation
(section 2.2), finite differences and closed forms."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import random_lq_points, random_quadrotor_points

from landing_jax.baselines import _quadrotor_numpy as sympy_quadrotor
from landing_jax.models import LQLanding, Quadrotor
from landing_jax.models.quadrotor import rotation_earth_to_body, skew
from landing_jax.ocp import PontryaginSystem

N_POINTS = 6


def _split(pmp, y):
    n = pmp.n_state
    return y[..., :n], y[..., n:]


@pytest.fixture(scope="module")
def quadrotor_pmp() -> PontryaginSystem:
    return PontryaginSystem(Quadrotor())


def _lq_pmp() -> PontryaginSystem:
    return PontryaginSystem(LQLanding(dim=3, n_constrained=1, weight=0.7))


def _points(pmp, rng, n=N_POINTS):
    if isinstance(pmp.ocp, Quadrotor):
        return random_quadrotor_points(rng, n)
    return random_lq_points(rng, n, pmp.n_state)


MODELS = {"quadrotor": lambda: PontryaginSystem(Quadrotor()), "lq": _lq_pmp}


# ---- the costate equation ---------------------------------------------------------------------


def test_quadrotor_costate_equation_matches_the_papers_position_and_velocity_lines(
    quadrotor_pmp, rng
):
    """lambda_p' = 0 and lambda_v' = -R(eta) lambda_p - S(w)^T lambda_v (paper, section 2.2)."""
    y = _points(quadrotor_pmp, rng)
    lam_dot = np.asarray(jax.jit(jax.vmap(quadrotor_pmp.canonical_rhs))(jnp.asarray(y)))[:, 12:]
    for yi, ldot in zip(y, lam_dot):
        eta, w = yi[6:9], yi[9:12]
        lam_p, lam_v = yi[12:15], yi[15:18]
        expected_v = -np.asarray(rotation_earth_to_body(eta)) @ lam_p - np.asarray(skew(w)).T @ lam_v
        np.testing.assert_array_equal(ldot[0:3], 0.0)
        np.testing.assert_allclose(ldot[3:6], expected_v, rtol=1e-12, atol=1e-12)


def test_quadrotor_canonical_system_matches_the_independent_sympy_derivation(quadrotor_pmp, rng):
    """The autodiff canonical system and its Jacobian agree with the SymPy-generated NumPy ones
    of the SciPy baseline (a derivation that shares no code with the autodiff one)."""
    y = _points(quadrotor_pmp, rng)
    params = (2.0, 9.81, 1.2416, 1.2416, 2.4832)
    rhs = np.asarray(jax.jit(jax.vmap(quadrotor_pmp.canonical_rhs))(jnp.asarray(y)))
    jac = np.asarray(jax.jit(jax.vmap(quadrotor_pmp.canonical_jacobian))(jnp.asarray(y)))
    np.testing.assert_allclose(rhs, sympy_quadrotor.canonical_rhs(y.T, params).T, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(
        jac, np.moveaxis(sympy_quadrotor.canonical_jacobian(y.T, params), -1, 0), rtol=1e-12, atol=1e-12
    )


@pytest.mark.parametrize("model", MODELS)
def test_the_costate_half_of_the_canonical_rhs_is_minus_the_central_difference_gradient_of_H(model, rng):
    """Every component of lambda' = -dH/dx in `canonical_rhs` agrees with central differences
    of H(x, lambda, u*) in x (u held at u*(x, lambda))."""
    pmp = MODELS[model]()
    step = 1e-6
    n = pmp.n_state
    eye = np.eye(n)

    @jax.jit
    def costate_and_shifted_h(y):
        x, lam = _split(pmp, y)
        u = pmp.optimal_control(x, lam)
        shifts = jnp.concatenate([eye, -eye]) * step
        h = jax.vmap(lambda dx: pmp.hamiltonian(x + dx, lam, u))(shifts)
        return pmp.canonical_rhs(y)[n:], h

    for y in _points(pmp, rng):
        costate, h = map(np.asarray, costate_and_shifted_h(jnp.asarray(y)))
        fd_gradient = (h[:n] - h[n:]) / (2 * step)
        np.testing.assert_allclose(-costate, fd_gradient, rtol=1e-6, atol=1e-7)


# ---- the optimal control --------------------------------------------------------------------


def test_quadrotor_optimal_control_is_the_papers_closed_form(quadrotor_pmp, rng):
    """u* = u_d - (lambda_vz / m, J^-1 lambda_w) / 2 with u_d = (m g, 0, 0, 0)."""
    y = _points(quadrotor_pmp, rng)
    model = quadrotor_pmp.ocp
    m, inertia = float(model.mass), np.asarray(model.inertia)
    u = np.asarray(jax.jit(jax.vmap(lambda z: quadrotor_pmp.optimal_control(*_split(quadrotor_pmp, z))))(y))
    lam = y[:, 12:]
    expected = np.stack(
        [m * model.gravity - lam[:, 5] / (2 * m), *(-lam[:, 9 + k] / (2 * inertia[k]) for k in range(3))],
        axis=1,
    )
    np.testing.assert_allclose(u, expected, rtol=1e-13, atol=1e-12)


@pytest.mark.parametrize("model", MODELS)
def test_optimal_control_is_a_stationary_point_and_minimum_of_H(model, rng):
    """dH/du = 0 at u*, and H(u* + d) - H(u*) = |d|^2 > 0 in random directions d (H_uu = 2 I for
    both models)."""
    pmp = MODELS[model]()
    m = pmp.ocp.n_control
    directions = rng.normal(size=(9, m)) * np.repeat([0.1, 1.0, 10.0], 3)[:, None]

    @jax.jit
    def probe(y):
        x, lam = _split(pmp, y)
        u = pmp.optimal_control(x, lam)
        grad_u = jax.grad(pmp.hamiltonian, argnums=2)(x, lam, u)
        h_star = pmp.hamiltonian(x, lam, u)
        h_moved = jax.vmap(lambda d: pmp.hamiltonian(x, lam, u + d))(jnp.asarray(directions))
        return grad_u, h_star, h_moved

    for y in _points(pmp, rng):
        grad_u, h_star, h_moved = map(np.asarray, probe(jnp.asarray(y)))
        np.testing.assert_allclose(grad_u, 0.0, atol=1e-10)
        increase = h_moved - h_star
        assert np.all(increase > 0)
        np.testing.assert_allclose(increase, np.sum(directions**2, axis=1), rtol=1e-9)


class _QuarticControlCost(LQLanding):
    """LQLanding with L + sum(u^4) / 4: not quadratic in u, so u* needs the Newton root find."""

    def running_cost(self, x, u):
        return super().running_cost(x, u) + 0.25 * jnp.sum(u**4)


def test_newton_optimal_control_agrees_with_the_closed_form_on_a_quadratic_problem(rng):
    """LQLanding(quadratic=False) takes the Optimistix Newton path for u*; it gives the same u*,
    canonical rhs and canonical Jacobian as the one-step closed form."""
    closed = PontryaginSystem(LQLanding(dim=3, n_constrained=1, weight=0.7, quadratic=True))
    newton = PontryaginSystem(LQLanding(dim=3, n_constrained=1, weight=0.7, quadratic=False))
    y = jnp.asarray(random_lq_points(rng, N_POINTS, 3))
    for name in ("canonical_rhs", "canonical_jacobian"):
        a = jax.jit(jax.vmap(getattr(closed, name)))(y)
        b = jax.jit(jax.vmap(getattr(newton, name)))(y)
        np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12)
    u_closed = jax.vmap(lambda z: closed.optimal_control(z[:3], z[3:]))(y)
    u_newton = jax.jit(jax.vmap(lambda z: newton.optimal_control(z[:3], z[3:])))(y)
    np.testing.assert_allclose(u_newton, u_closed, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(u_closed, -0.5 * y[:, 3:], rtol=1e-14)  # u* = -lambda / 2


def test_newton_optimal_control_solves_dH_du_zero_for_a_non_quadratic_cost(rng):
    """With L = 1 + q|x|^2 + |u|^2 + sum(u^4)/4 (u* has no closed form) the Newton root find
    reaches dH/du = u^3 + 2 u + lambda = 0, and u* minimises H."""
    pmp = PontryaginSystem(_QuarticControlCost(dim=3, n_constrained=1, quadratic=False))
    y = jnp.asarray(random_lq_points(rng, N_POINTS, 3) * 5.0)
    x, lam = y[:, :3], y[:, 3:]
    u = np.asarray(jax.jit(jax.vmap(pmp.optimal_control))(x, lam))
    np.testing.assert_allclose(u**3 + 2 * u + np.asarray(lam), 0.0, atol=1e-10)
    h = jax.vmap(pmp.hamiltonian)
    for d in (1e-2, -1e-2):
        assert np.all(np.asarray(h(x, lam, u + d)) > np.asarray(h(x, lam, u)))


# ---- transversality and the terminal conditions -------------------------------------------------


def test_quadrotor_transversality_is_exactly_lambda_psi(quadrotor_pmp, rng):
    """The terminal set leaves only psi free, so N^T lambda = lambda_psi, at any state."""
    y = _points(quadrotor_pmp, rng)
    x, lam = _split(quadrotor_pmp, jnp.asarray(y))
    trans = np.asarray(jax.vmap(quadrotor_pmp.transversality)(x, lam))
    assert trans.shape == (N_POINTS, 1)
    np.testing.assert_array_equal(trans[:, 0], y[:, 12 + 8])


def test_quadrotor_terminal_conditions_are_the_baselines_twelve_components(quadrotor_pmp, rng):
    """(g(x), N^T lambda) = (p, v, phi, theta, w, lambda_psi): the components of y that the
    SciPy baseline sets to zero at t_f."""
    from landing_jax.baselines.scipy_quadrotor import TERMINAL_INDICES

    y = _points(quadrotor_pmp, rng)
    x, lam = _split(quadrotor_pmp, jnp.asarray(y))
    conditions = np.asarray(jax.vmap(quadrotor_pmp.terminal_conditions)(x, lam))
    np.testing.assert_array_equal(conditions, y[:, TERMINAL_INDICES])


def test_lq_transversality_is_exactly_the_free_costates(rng):
    """For LQLanding(dim=3, n_constrained=1) x_1, x_2 are free: N^T lambda = lambda[1:]."""
    pmp = _lq_pmp()
    y = jnp.asarray(random_lq_points(rng, N_POINTS, 3))
    trans = np.asarray(jax.vmap(pmp.transversality)(y[:, :3], y[:, 3:]))
    np.testing.assert_array_equal(trans, np.asarray(y[:, 4:]))


# ---- the canonical Jacobian -------------------------------------------------------------------


@pytest.mark.parametrize("model", MODELS)
def test_structured_canonical_jacobian_equals_jacfwd_of_canonical_rhs(model, rng):
    """canonical_jacobian (second derivatives of H and the implicit function theorem for u*)
    equals forward-mode differentiation through canonical_rhs, u* included."""
    pmp = MODELS[model]()
    y = jnp.asarray(_points(pmp, rng))
    structured = jax.jit(jax.vmap(pmp.canonical_jacobian))(y)
    automatic = jax.jit(jax.vmap(jax.jacfwd(pmp.canonical_rhs)))(y)
    np.testing.assert_allclose(structured, automatic, rtol=1e-11, atol=1e-11)


def test_hovering_at_the_origin_with_zero_costate_is_an_equilibrium():
    """y = 0 is a rest point of the quadrotor's canonical system (u* = u_d there); this is why the
    all-zero initial guess makes the free-time Newton matrix singular."""
    pmp = PontryaginSystem(Quadrotor())

    @eqx.filter_jit
    def hover_rhs(pmp):
        return pmp.canonical_rhs(jnp.zeros(2 * pmp.n_state))

    np.testing.assert_array_equal(hover_rhs(pmp), 0.0)  # hovering at the origin is an equilibrium


class _CountingLQ(LQLanding):
    """LQLanding that counts how often its dynamics is traced (run as Python)."""

    def dynamics(self, x, u):
        _DYNAMICS_CALLS.append(1)
        return u


_DYNAMICS_CALLS = []


def test_the_canonical_system_is_traced_once_per_signature_not_once_per_use():
    # The solvers call these per-point functions under many vmaps, jvps and loop bodies; tracing
    # the Python each time made tracing a pipeline take longer than compiling it.
    pmp = PontryaginSystem(_CountingLQ(dim=2, n_constrained=1))
    y = jnp.ones(4)

    def uses(n):
        ys = jnp.ones((n, 4))
        jax.make_jaxpr(jax.vmap(pmp.canonical_rhs))(ys)
        jax.make_jaxpr(jax.vmap(jax.jacfwd(pmp.canonical_rhs)))(ys)
        jax.make_jaxpr(lambda a: jax.lax.fori_loop(0, 2, lambda i, b: pmp.canonical_rhs(b), a))(y)

    uses(5)
    first = len(_DYNAMICS_CALLS)
    assert first > 0
    uses(7)  # other batch sizes and the same transformations: no new trace of the model
    assert len(_DYNAMICS_CALLS) == first
    jax.make_jaxpr(pmp.canonical_rhs)(jnp.ones(4, jnp.float32))  # a new signature is traced
    assert len(_DYNAMICS_CALLS) > first


def test_turning_earth_axes_about_the_vertical_maps_extremals_to_extremals(quadrotor_pmp, rng):
    # The pipeline's rotated candidates rely on this symmetry: the canonical flow commutes with
    # the turn (the yaw rate is not shifted), and the running cost along it is unchanged.
    model = quadrotor_pmp.ocp
    y = jnp.asarray(random_quadrotor_points(rng, N_POINTS))
    angle = jnp.asarray(rng.uniform(-4.0, 4.0, N_POINTS))
    x, lam = _split(quadrotor_pmp, y)
    x_t, lam_t = model.rotated_about_vertical(x, lam, angle)
    rhs = jax.vmap(quadrotor_pmp.canonical_rhs)
    f, f_t = rhs(y), rhs(jnp.concatenate([x_t, lam_t], -1))
    dx_t, dlam_t = model.rotated_about_vertical(f[:, :12], f[:, 12:], angle)
    np.testing.assert_allclose(np.asarray(f_t), np.asarray(jnp.concatenate([dx_t.at[:, 8].add(-angle), dlam_t], -1)),
                               rtol=1e-12, atol=1e-12)
    cost = jax.vmap(lambda x, lam: model.running_cost(x, quadrotor_pmp.optimal_control(x, lam)))
    np.testing.assert_allclose(np.asarray(cost(x_t, lam_t)), np.asarray(cost(x, lam)), rtol=1e-13)
    # A turn by 2 pi only shifts the yaw, exactly.
    x_w, lam_w = model.rotated_about_vertical(x, lam, jnp.full(N_POINTS, 2 * jnp.pi))
    np.testing.assert_array_equal(np.asarray(x_w), np.asarray(x.at[:, 8].add(2 * jnp.pi)))
    np.testing.assert_array_equal(np.asarray(lam_w), np.asarray(lam))


class _QuadrotorGeneralTerminalSet(Quadrotor):
    """The quadrotor with its affine terminal constraint treated as a general one."""

    linear_terminal_constraint = False


def test_the_affine_terminal_set_shortcut_equals_the_projected_null_basis(quadrotor_pmp, rng):
    """`linear_terminal_constraint` skips the projection of N0 onto the null space of dg/dx;
    for the quadrotor's affine g the general formula gives the same terminal conditions."""
    general = PontryaginSystem(_QuadrotorGeneralTerminalSet())
    y = _points(quadrotor_pmp, rng)
    x, lam = _split(quadrotor_pmp, jnp.asarray(y))
    short = np.asarray(jax.vmap(quadrotor_pmp.terminal_conditions)(x, lam))
    projected = np.asarray(jax.vmap(general.terminal_conditions)(x, lam))
    np.testing.assert_array_equal(short, projected)


def test_rotor_thrusts_invert_the_rotor_map():
    # The closed-form inverse of E: E F = u for any controls, and F = E^-1 u elementwise.
    model = Quadrotor()
    u = jnp.asarray(np.random.default_rng(0).normal(size=(3, 5, 4)))
    thrusts = model.rotor_thrusts(u)
    np.testing.assert_allclose(np.einsum("ij,abj->abi", np.asarray(model.rotor_matrix()), np.asarray(thrusts)),
                               np.asarray(u), rtol=0, atol=1e-13)
