"""Pontryagin's minimum principle, derived from (f, L, g) by autodiff alone.

Nothing here is typed in for a particular model: the Hamiltonian is H = L + lambda . f, the
costate equation is lambda' = -dH/dx, u* minimises H (one exact Newton step when f is affine
and L quadratic in u, else a Newton root find of dH/du = 0 with optimistix), and the
transversality condition lambda(tf) = grad g(x(tf))^T alpha is written without the multipliers
alpha as N(x)^T lambda = 0, where the columns of N(x) span the null space of dg/dx.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._linalg import spd_solve
from ._problem import AbstractOptimalControlProblem


def _traced_once(method):
    """Wrap a per-point method in `eqx.filter_jit`, so that its jaxpr is traced once per
    signature and reused (with its derivatives and batched forms, which JAX memoises per
    jaxpr) wherever the solvers call it: a pipeline calls these functions hundreds of times
    while it is traced, and without this, tracing took longer than XLA's compilation."""
    return eqx.filter_jit(method)


def _null_space_basis(jacobian: np.ndarray) -> np.ndarray:
    """Orthonormal basis (n, n - k) of the null space of a full-rank (k, n) matrix; each column
    is signed so that its largest entry is positive (so that e.g. lambda_psi comes out as +lambda_psi)."""
    k, n = jacobian.shape
    _, s, vt = np.linalg.svd(jacobian)
    if k and s[-1] < 1e-10 * s[0]:
        raise ValueError("the terminal constraint Jacobian dg/dx is rank deficient at the terminal state")
    basis = vt[k:].T
    signs = np.sign(basis[np.argmax(np.abs(basis), axis=0), np.arange(n - k)])
    basis = basis * signs
    basis[np.abs(basis) < 1e-15] = 0.0
    return basis


class PontryaginSystem(eqx.Module):
    """The state-costate (canonical) system and boundary conditions of an optimal control problem."""

    ocp: AbstractOptimalControlProblem
    null_basis: np.ndarray
    newton_control_tol: float = eqx.field(static=True, default=1e-12)

    def __init__(self, ocp: AbstractOptimalControlProblem, newton_control_tol: float = 1e-12):
        self.ocp = ocp
        self.newton_control_tol = newton_control_tol
        with jax.ensure_compile_time_eval():
            x_end = ocp.terminal_state()
            jac = np.asarray(jax.jacfwd(ocp.terminal_constraint)(x_end), dtype=np.float64)
        self.null_basis = _null_space_basis(jac.reshape(ocp.n_terminal, ocp.n_state))

    @property
    def n_state(self) -> int:
        return self.ocp.n_state

    def hamiltonian(self, x: Float[Array, " n"], lam: Float[Array, " n"], u: Float[Array, " m"]):
        """Return H(x, lambda, u) = L(x, u) + lambda . f(x, u) (a scalar)."""
        return self.ocp.running_cost(x, u) + jnp.dot(lam, self.ocp.dynamics(x, u))

    @_traced_once
    def optimal_control(self, x: Float[Array, " n"], lam: Float[Array, " n"]) -> Float[Array, " m"]:
        """Return u*(x, lambda) = argmin_u H(x, lambda, u), shape (m,)."""
        u_ref = self.ocp.reference_control(x)
        grad_u = jax.grad(self.hamiltonian, argnums=2)
        if self.ocp.control_affine_quadratic:
            # H is quadratic in u: one Newton step from any point is exact. f is affine in u, so
            # H_uu = L_uu: the Hessian of the running cost alone, not of H through f (the same
            # numbers, and a several times smaller program at every call site).
            hess_u = jax.hessian(self.ocp.running_cost, argnums=1)(x, u_ref)
            return u_ref - spd_solve(hess_u, grad_u(x, lam, u_ref))
        import optimistix as optx  # only for a model without the closed form (not at import)

        solver = optx.Newton(rtol=self.newton_control_tol, atol=self.newton_control_tol)
        sol = optx.root_find(lambda u, _: grad_u(x, lam, u), solver, u_ref, throw=False)
        return sol.value

    @_traced_once
    def optimal_hamiltonian(self, x: Float[Array, " n"], lam: Float[Array, " n"]) -> Float[Array, ""]:
        """Return H(x, lambda, u*(x, lambda))."""
        return self.hamiltonian(x, lam, self.optimal_control(x, lam))

    @_traced_once
    def canonical_rhs(self, y: Float[Array, " 2n"]) -> Float[Array, " 2n"]:
        """Return y' = (f(x, u*), -dH/dx(x, lambda, u*)) for y = (x, lambda), in original time."""
        n = self.n_state
        x, lam = y[:n], y[n:]
        u = self.optimal_control(x, lam)
        # f and -dH/dx = -(L_x + f_x^T lambda) from one pass through f and its pullback (not a
        # pass for f and another inside jax.grad of H): the same numbers, a smaller program.
        f, pullback = jax.vjp(lambda x: self.ocp.dynamics(x, u), x)
        (f_x_lam,) = pullback(lam)
        return jnp.concatenate([f, -(jax.grad(self.ocp.running_cost, argnums=0)(x, u) + f_x_lam)])

    @_traced_once
    def canonical_jacobian(self, y: Float[Array, " 2n"]) -> Float[Array, "2n 2n"]:
        """Return d(canonical_rhs)/dy, shape (2n, 2n), from second derivatives of H.

        With H* (x, lambda) = H(x, lambda, u*(x, lambda)), the canonical system is
        Omega grad H* and its Jacobian is Omega (H_yy - H_yu H_uu^-1 H_uy) at u* (implicit function
        theorem on dH/du = 0). One forward pass with n + m tangents through (f, grad_(x,u) H)
        gives every block; this is several times cheaper than `jax.jacfwd(canonical_rhs)`,
        which would differentiate through the computation of u* itself.
        """
        return self.canonical_rhs_and_jacobian(y)[1]

    @_traced_once
    def canonical_rhs_and_jacobian(self, y: Float[Array, " 2n"]) -> tuple[Float[Array, " 2n"], Float[Array, "2n 2n"]]:
        """Return (`canonical_rhs`, `canonical_jacobian`) at y: the RHS is the primal value of
        the Jacobian's forward pass (the same numbers as `canonical_rhs`, at no extra cost)."""
        n = self.n_state
        x, lam = y[:n], y[n:]
        u = self.optimal_control(x, lam)

        def first_derivatives(x, u):
            # f, H_x and H_u as `canonical_rhs` forms them (one pass through f and its pullback).
            f, pullback = jax.vjp(self.ocp.dynamics, x, u)
            f_x_lam, f_u_lam = pullback(lam)
            l_x, l_u = jax.grad(self.ocp.running_cost, argnums=(0, 1))(x, u)
            out = (f, l_x + f_x_lam, l_u + f_u_lam)
            return out, out[:2]

        jac, (f, h_x) = jax.jacfwd(first_derivatives, argnums=(0, 1), has_aux=True)(x, u)
        (f_x, f_u), (h_xx, h_xu), (h_ux, h_uu) = jac
        zeros = jnp.zeros((n, n), y.dtype)
        h_yy = jnp.block([[h_xx, f_x.T], [f_x, zeros]])  # y = (x, lambda); H_(lambda lambda) = 0
        h_yu = jnp.concatenate([h_xu, f_u], axis=0)  # (2n, m): H_(lambda u) = f_u
        hess = h_yy - h_yu @ spd_solve(h_uu, h_yu.T)
        return jnp.concatenate([f, -h_x]), jnp.concatenate([hess[n:], -hess[:n]], axis=0)

    def transversality(self, x: Float[Array, " n"], lam: Float[Array, " n"]) -> Float[Array, " n-k"]:
        """Return N(x)^T lambda, shape (n - k,): zero iff lambda = (dg/dx)^T alpha for some alpha.

        N(x) = P(x) N0 projects the null basis N0 at the terminal state onto the null space of
        dg/dx at x (P = I - G^T (G G^T)^-1 G), so this stays exact for nonlinear g; for an affine
        g (`linear_terminal_constraint`) P N0 = N0.
        """
        basis = jnp.asarray(self.null_basis, dtype=x.dtype)
        if self.ocp.linear_terminal_constraint:
            return basis.T @ lam  # P(x) N0 = N0: dg/dx is the constant whose null space N0 spans
        g_x = jax.jacfwd(self.ocp.terminal_constraint)(x)
        correction = g_x.T @ spd_solve(g_x @ g_x.T, g_x @ basis)
        return (basis - correction).T @ lam

    @_traced_once
    def terminal_conditions(self, x: Float[Array, " n"], lam: Float[Array, " n"]) -> Float[Array, " n"]:
        """Return (g(x), N(x)^T lambda), shape (n,): the terminal set and transversality."""
        return jnp.concatenate([self.ocp.terminal_constraint(x), self.transversality(x, lam)])
