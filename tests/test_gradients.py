"""Gradients of converged BVP solutions, by implicit differentiation (`implicit_solution`).

On a fixed mesh the discrete free-time solution is a smooth function of x0 and of the model's
mass and inertia. Reverse-mode gradients through `implicit_solution` (never through Newton
iterations) must agree with central differences of re-solved problems, for the cost, t_f and
the whole trajectory at once; and, by Pontryagin's principle, the gradient of the optimal cost
is the initial costate: grad_x0 V(x0) = lambda(0). All checks share one compiled function,
run on one batch: the perturbed initial states for the differences and the centre state."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import reference_guess, uniform_mesh

from landing_jax.bvp import ChordNewton, CollocationSolver, implicit_solution
from landing_jax.models import Quadrotor
from landing_jax.ocp import LandingArgs, PontryaginBVP, path_cost

INDEX, N_NODES = 9, 101
COMPONENTS = [0, 2, 4, 6, 8, 10]  # x, z, v_y, phi, psi, q
VALUE_STEP = 1e-3  # differences of the cost in each component, against lambda(0)
STEP = 1e-4  # differences along random directions, against the implicit gradients
INERTIA = (1.2416, 1.2416, 2.4832)


@pytest.fixture(scope="module")
def problem(reference):
    x0, tf, y = reference_guess(reference, [INDEX], N_NODES)
    direction = np.random.default_rng(1).normal(size=12)
    shifts = [STEP * direction, -STEP * direction]
    for c in COMPONENTS:
        shifts += [VALUE_STEP * np.eye(12)[c], -VALUE_STEP * np.eye(12)[c]]
    x0s = jnp.asarray(x0 + np.array(shifts + [np.zeros(12)]))  # the centre state is the last row
    batch = x0s.shape[0]
    # The same fixed mesh for every solve, so that the discrete solution is smooth in x0.
    solver = CollocationSolver(tol=1e-3, max_mesh_refinements=0, newton=ChordNewton(tol_factor=1e-6))
    tau = uniform_mesh(batch, N_NODES)
    weights = jnp.asarray(np.random.default_rng(0).normal(size=(N_NODES, 24)))

    def functionals(x0s, mass, inertia):
        """Per-row (cost, a random linear functional of cost, t_f and y); and the solution."""
        bvp = PontryaginBVP(Quadrotor(mass=mass, inertia=inertia), free_time=True)
        args = LandingArgs(x0s, jnp.zeros(batch))
        sol = solver.solve(*jax.lax.stop_gradient((bvp, tau, jnp.asarray(np.repeat(y, batch, 0)),
                                                   jnp.full((batch, 1), tf[0]), args)))
        ys, ps = jax.vmap(implicit_solution, in_axes=(None, 0, 0, 0, 0))(bvp, tau, sol.y, sol.p, args)
        fs = jax.vmap(jax.vmap(bvp.rhs, in_axes=(0, 0, None, None)))(tau, ys, ps, args)
        cost = jax.vmap(path_cost, in_axes=(None, 0, 0, 0, 0))(bvp.pmp, tau, ys, fs, ps[:, 0])
        mixed = cost + ps[:, 0] + jnp.sum(weights * ys, axis=(1, 2))
        return jnp.stack([cost, mixed]), sol

    # Rows are independent, so the gradient of a sum over rows holds every row's gradient.
    def summed(x0s, mass, inertia):
        values, sol = functionals(x0s, mass, inertia)
        return values.sum(axis=1), (values, sol)

    jac = eqx.filter_jit(jax.jacrev(summed, argnums=(0, 1, 2), has_aux=True))
    return jac, (x0s, jnp.asarray(2.0), jnp.asarray(INERTIA)), direction


@pytest.fixture(scope="module")
def centre(problem):
    jac, theta, _ = problem
    grads, (values, sol) = jac(*theta)
    assert np.asarray(sol.newton_residual).max() < 1e-8
    assert np.all(np.isfinite(np.asarray(sol.y)))
    return grads, values, sol


def test_gradient_of_cost_tf_and_trajectory_in_x0_matches_central_differences(problem, centre):
    _, _, direction = problem
    grads, values, _ = centre
    predicted = float(np.asarray(grads[0])[1, -1] @ direction)
    mixed = np.asarray(values[1])
    np.testing.assert_allclose(predicted, (mixed[0] - mixed[1]) / (2 * STEP), rtol=1e-5)


def test_gradient_in_mass_and_inertia_matches_central_differences(problem, centre):
    jac, (x0s, mass, inertia), _ = problem
    grads, _, _ = centre
    d_mass, d_inertia = 0.3, jnp.asarray([0.2, -0.1, 0.4])
    predicted = float(grads[1][1] * d_mass + jnp.dot(grads[2][1], d_inertia))
    plus = jac(x0s, mass + STEP * d_mass, inertia + STEP * d_inertia)[1][0][1].sum()
    minus = jac(x0s, mass - STEP * d_mass, inertia - STEP * d_inertia)[1][0][1].sum()
    np.testing.assert_allclose(predicted, float(plus - minus) / (2 * STEP), rtol=1e-5)


def test_initial_costate_is_the_gradient_of_the_optimal_cost(centre):
    grads, values, sol = centre
    lam0 = np.asarray(sol.y[-1, 0, 12:])
    cost = np.asarray(values[0])
    n = 2 * len(COMPONENTS)
    fd = (cost[2:2 + n:2] - cost[3:3 + n:2]) / (2 * VALUE_STEP)
    np.testing.assert_allclose(fd, lam0[COMPONENTS], rtol=1e-4, atol=1e-4 * np.abs(lam0).max())
    # The implicit gradient of the discrete cost says the same, to the discretisation error.
    np.testing.assert_allclose(np.asarray(grads[0])[0, -1], lam0, atol=1e-4 * np.abs(lam0).max())
