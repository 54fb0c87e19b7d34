"""A landing problem with a closed-form optimal solution, to test the solver's accuracy and order.

x' = u in R^d, L = 1 + q |x|^2 + |u|^2, terminal set x_i = 0 for the first k components (the
others are free, so their costates vanish at t_f). Each component obeys x'' = q x, so with
a = sqrt(q):
  constrained  (i < k):  x_i(t) = x0_i sinh(a (tf - t)) / sinh(a tf)
  free        (i >= k):  x_i(t) = x0_i cosh(a (tf - t)) / cosh(a tf)
and lambda = -2 x'. For a free final time, H(tf) = 0 reads
  1 + q |x0_free|^2 / cosh^2(a tf) - q |x0_con|^2 / sinh^2(a tf) = 0,
which has one root; with k = d it is tf = asinh(a |x0|) / a.
"""

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ..ocp._problem import AbstractOptimalControlProblem


class LQLanding(AbstractOptimalControlProblem):
    """x' = u, L = 1 + q |x|^2 + |u|^2, terminal constraint x[:k] = 0."""

    weight: float = eqx.field(static=True)
    n_state: int = eqx.field(static=True)
    n_control: int = eqx.field(static=True)
    n_terminal: int = eqx.field(static=True)
    control_affine_quadratic: bool = eqx.field(static=True)

    def __init__(self, dim: int = 2, n_constrained: int = 1, weight: float = 1.0, quadratic=True):
        self.weight = float(weight)
        self.n_state = self.n_control = dim
        self.n_terminal = n_constrained
        self.control_affine_quadratic = quadratic

    def dynamics(self, x, u):
        return u

    def running_cost(self, x, u):
        return 1.0 + self.weight * jnp.dot(x, x) + jnp.dot(u, u)

    def terminal_constraint(self, x):
        return x[: self.n_terminal]

    def terminal_state(self):
        return jnp.zeros(self.n_state)

    # ---- the closed-form solution -------------------------------------------------------
    def exact_solution(self, x0, tf, t):
        """Return (x, lam) at times t for the fixed final time tf, shapes (len(t), d) each."""
        a = np.sqrt(self.weight)
        x0 = np.asarray(x0, dtype=float)
        t = np.asarray(t, dtype=float)[:, None]
        k = self.n_terminal
        con = np.sinh(a * (tf - t)) / np.sinh(a * tf)
        free = np.cosh(a * (tf - t)) / np.cosh(a * tf)
        dcon = -a * np.cosh(a * (tf - t)) / np.sinh(a * tf)
        dfree = -a * np.sinh(a * (tf - t)) / np.cosh(a * tf)
        shape = np.concatenate([np.repeat(con, k, 1), np.repeat(free, self.n_state - k, 1)], 1)
        dshape = np.concatenate([np.repeat(dcon, k, 1), np.repeat(dfree, self.n_state - k, 1)], 1)
        return x0 * shape, -2.0 * x0 * dshape

    def exact_cost(self, x0, tf):
        """Return the optimal cost for the fixed final time tf."""
        a = np.sqrt(self.weight)
        x0 = np.asarray(x0, dtype=float)
        k = self.n_terminal
        # integral of q s^2 + s'^2 for s = sinh(a(tf-t))/sinh(a tf) is a coth(a tf); for the
        # cosh shape it is a tanh(a tf).
        return (
            tf
            + np.sum(x0[:k] ** 2) * a / np.tanh(a * tf)
            + np.sum(x0[k:] ** 2) * a * np.tanh(a * tf)
        )

    def exact_free_final_time(self, x0) -> float:
        """Return the optimal free final time (the root of H(tf) = 0, by bisection)."""
        a, q = np.sqrt(self.weight), self.weight
        x0 = np.asarray(x0, dtype=float)
        k = self.n_terminal
        con, free = np.sum(x0[:k] ** 2), np.sum(x0[k:] ** 2)

        def h(tf):
            return 1 + q * free / np.cosh(a * tf) ** 2 - q * con / np.sinh(a * tf) ** 2

        lo, hi = 1e-8, 1.0
        while h(hi) < 0:
            hi *= 2
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if h(mid) < 0 else (lo, mid)
        return 0.5 * (lo + hi)
