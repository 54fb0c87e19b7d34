"""Two-point boundary value problems with separated boundary conditions and unknown parameters."""

import abc

import equinox as eqx
import jax
from jaxtyping import Array, Float, PyTree


class AbstractTwoPointBVP(eqx.Module):
    """dy/dtau = rhs(tau, y, p, args) on [0, 1], bc_left(y(0), p, args) = 0, bc_right(y(1), p, args) = 0.

    y has `n_state` components, p has `n_params` (unknown parameters, e.g. a free final time).
    The boundary conditions are separated, with `n_left` equations at tau = 0 and
    `n_state + n_params - n_left` at tau = 1; this is what makes the Newton matrix almost block
    diagonal, so it factorises in O(N n^3). `args` carries per-path data (e.g. the initial state)
    and is batched alongside y.
    """

    n_state: eqx.AbstractVar[int]
    n_params: eqx.AbstractVar[int]
    n_left: eqx.AbstractVar[int]

    @abc.abstractmethod
    def rhs(self, tau: Float[Array, ""], y: Float[Array, " n"], p: Float[Array, " n_p"], args: PyTree):
        """Return dy/dtau, shape (n,)."""

    def rhs_jacobian(self, tau, y, p, args):
        """Return (d rhs / dy (n, n), d rhs / dp (n, n_p)). Override when structure makes it cheaper."""
        return jax.jacfwd(self.rhs, argnums=(1, 2))(tau, y, p, args)

    @abc.abstractmethod
    def bc_left(self, ya: Float[Array, " n"], p: Float[Array, " n_p"], args: PyTree):
        """Return the residuals at tau = 0, shape (n_left,)."""

    @abc.abstractmethod
    def bc_right(self, yb: Float[Array, " n"], p: Float[Array, " n_p"], args: PyTree):
        """Return the residuals at tau = 1, shape (n + n_p - n_left,)."""

    @property
    def n_right(self) -> int:
        return self.n_state + self.n_params - self.n_left
