"""Pontryagin's costate is the gradient of the value: lambda(0) = grad_x0 V(x0), checked by
central differences of the optimal cost of free-time solves around a reference state."""

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from helpers import reference_guess, simpson_cost, uniform_mesh

from landing_jax.bvp import CollocationSolver
from landing_jax.models import Quadrotor
from landing_jax.ocp import LandingArgs, PontryaginBVP

COMPONENTS = [0, 2, 4, 6, 8, 10]  # x, z, v_y, phi, psi, q


def test_costate_at_t0_is_the_gradient_of_the_optimal_cost(reference):
    index, step, n_nodes = 17, 1e-3, 101
    x0, tf, y = reference_guess(reference, [index], n_nodes)
    shifts = np.zeros((2 * len(COMPONENTS) + 1, 12))
    for k, c in enumerate(COMPONENTS):
        shifts[2 * k, c], shifts[2 * k + 1, c] = step, -step
    batch = shifts.shape[0]
    x0s = x0 + shifts
    # The same fixed mesh for every solve, so that the discrete cost is a smooth function of x0.
    solver = CollocationSolver(tol=1e-3, max_mesh_refinements=0, newton_tol_factor=1e-6)
    bvp = PontryaginBVP(Quadrotor(), free_time=True)
    sol = eqx.filter_jit(lambda *a: solver.solve(bvp, *a))(
        uniform_mesh(batch, n_nodes), jnp.asarray(np.repeat(y, batch, 0)),
        jnp.full((batch, 1), tf[0]), LandingArgs(jnp.asarray(x0s), jnp.zeros(batch)),
    )
    assert np.asarray(sol.newton_residual).max() < 1e-8
    assert np.all(np.isfinite(np.asarray(sol.y)))
    cost = np.array([
        simpson_cost(bvp.pmp, sol.tau[b], sol.y[b], sol.f[b], sol.p[b, 0]) for b in range(batch)
    ])
    fd = (cost[0:-1:2] - cost[1:-1:2]) / (2 * step)
    lam0 = np.asarray(sol.y[-1, 0, 12:])[COMPONENTS]
    np.testing.assert_allclose(fd, lam0, rtol=1e-4, atol=1e-4 * np.abs(lam0).max())
