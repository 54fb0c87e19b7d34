"""Shared problem setups and small utilities for the tests."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from landing_jax.models import LQLanding
from landing_jax.ocp import AbstractOptimalControlProblem, PontryaginSystem


def lq_problem() -> LQLanding:
    """The analytic landing problem of the solver tests: x' = u in R^2, L = 1 + |x|^2 + |u|^2,
    terminal constraint x_0 = 0 (x_1 free)."""
    return LQLanding(dim=2, n_constrained=1, weight=1.0)


def uniform_mesh(batch: int, n_nodes: int) -> jnp.ndarray:
    """Return the uniform mesh on [0, 1] repeated over the batch, shape (batch, n_nodes)."""
    return jnp.tile(jnp.linspace(0.0, 1.0, n_nodes), (batch, 1))


def random_quadrotor_points(rng: np.random.Generator, n: int) -> np.ndarray:
    """Return n random y = (x, lambda) of the quadrotor, shape (n, 24), with roll and pitch in
    [-1.2, 1.2] (well away from the singular pitch +-pi/2)."""
    y = rng.normal(size=(n, 24))
    y[:, 6:9] = rng.uniform(-1.2, 1.2, size=(n, 3))
    return y


def random_lq_points(rng: np.random.Generator, n: int, dim: int) -> np.ndarray:
    """Return n random y = (x, lambda) of an LQLanding of dimension dim, shape (n, 2 dim)."""
    return rng.normal(size=(n, 2 * dim))


def linear_state_guess(x0: np.ndarray, x_end: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """The simplest guess: x interpolated linearly from x0 to x_end, zero costate; (N, 2n)."""
    x = x0[None] * (1.0 - tau[:, None]) + x_end[None] * tau[:, None]
    return np.concatenate([x, np.zeros_like(x)], axis=1)


def hermite_midpoints(tau: np.ndarray, y: np.ndarray, f: np.ndarray) -> np.ndarray:
    """y_mid = (y_i + y_{i+1}) / 2 - h_i (f_{i+1} - f_i) / 8: the cubic interpolant at the
    interval midpoints, shape (N - 1, n)."""
    h = np.diff(tau)[:, None]
    return 0.5 * (y[1:] + y[:-1]) - 0.125 * h * (f[1:] - f[:-1])


def running_cost_along(pmp: PontryaginSystem, y) -> np.ndarray:
    """L(x, u*(x, lambda)) at each row of y (M, 2n), shape (M,)."""
    n = pmp.n_state

    def one(z):
        x, lam = z[:n], z[n:]
        return pmp.ocp.running_cost(x, pmp.optimal_control(x, lam))

    return np.asarray(jax.jit(jax.vmap(one))(jnp.asarray(y)))


def hamiltonian_along(pmp: PontryaginSystem, y) -> np.ndarray:
    """H(x, lambda, u*) at each row of y (M, 2n), shape (M,)."""
    n = pmp.n_state
    return np.asarray(
        jax.jit(jax.vmap(lambda z: pmp.optimal_hamiltonian(z[:n], z[n:])))(jnp.asarray(y))
    )


def simpson_cost(pmp: PontryaginSystem, tau, y, f, tf) -> float:
    """Return the cost t_f * int_0^1 L dtau of one collocation solution by Simpson's rule on
    each interval (L at the nodes and at the Hermite midpoints). tau (N,), y and f (N, 2n) with
    f = dy/dtau."""
    tau, y, f = np.asarray(tau), np.asarray(y), np.asarray(f)
    l_nodes = running_cost_along(pmp, y)
    l_mid = running_cost_along(pmp, hermite_midpoints(tau, y, f))
    h = np.diff(tau)
    return float(tf) * float(np.sum(h / 6.0 * (l_nodes[:-1] + 4.0 * l_mid + l_nodes[1:])))


def observed_orders(errors) -> np.ndarray:
    """log2 of the ratios of successive errors, for meshes whose size doubles each time."""
    errors = np.asarray(errors, dtype=float)
    return np.log2(errors[:-1] / errors[1:])


def reference_guess(reference: dict, indices, n_nodes: int):
    """Return (x0 (B, 12), tf (B,), y (B, n_nodes, 24)): reference paths linearly interpolated
    from their uniform 101-node grid onto a uniform grid of n_nodes."""
    indices = list(indices)
    tau = np.linspace(0.0, 1.0, n_nodes)
    paths = np.concatenate([reference["x"], reference["lam"]], axis=-1)[indices]
    y = np.stack(
        [
            np.stack([np.interp(tau, reference["tau"], path[:, k]) for k in range(path.shape[1])], 1)
            for path in paths
        ]
    )
    return reference["x0"][indices].copy(), reference["tf"][indices].copy(), y


class DampedPendulum(AbstractOptimalControlProblem):
    """A small nonlinear problem: x = (angle, rate), x' = (rate, -sin(angle) - 0.1 rate + u),
    L = 1 + |x|^2 + u^2, terminal set angle = 0 (rate free). Its canonical Jacobian varies
    along a path, unlike LQLanding's."""

    n_state: int = eqx.field(static=True, default=2)
    n_control: int = eqx.field(static=True, default=1)
    n_terminal: int = eqx.field(static=True, default=1)
    control_affine_quadratic: bool = eqx.field(static=True, default=True)

    def dynamics(self, x, u):
        return jnp.stack([x[1], -jnp.sin(x[0]) - 0.1 * x[1] + u[0]])

    def running_cost(self, x, u):
        return 1.0 + jnp.dot(x, x) + jnp.dot(u, u)

    def terminal_constraint(self, x):
        return x[:1]

    def terminal_state(self):
        return jnp.zeros(2)
