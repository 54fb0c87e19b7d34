"""The Pontryagin boundary value problem of an optimal control problem, fixed or free final time.

Time is scaled to tau = t / t_f in [0, 1] and y = (x, lambda). With a fixed final time, t_f is
per-path data in `args`; with a free final time it is the one unknown parameter p = (t_f,) and
the extra condition is H(t_f) = 0, or t_f * H(t_f) = 0 (the paper's time-scaled Hamiltonian,
which measured more robust from poor guesses). Both versions come from this one class.
"""

from typing import Literal

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..bvp._problem import AbstractTwoPointBVP
from ._pmp import PontryaginSystem
from ._problem import AbstractOptimalControlProblem


class LandingArgs(eqx.Module):
    """Per-path data of a Pontryagin BVP: the initial state, and t_f when it is fixed."""

    x0: Float[Array, " n"]
    tf: Float[Array, ""]


FreeTimeCondition = Literal["hamiltonian", "scaled_hamiltonian"]


class PontryaginBVP(AbstractTwoPointBVP):
    """y = (x, lambda) on tau in [0, 1]; y' = t_f (f(x, u*), -dH/dx); x(0) = x0;
    g(x(1)) = 0; N^T lambda(1) = 0; and, for a free final time, H(1) = 0 (or t_f H(1) = 0)."""

    pmp: PontryaginSystem
    free_time: bool = eqx.field(static=True)
    free_time_condition: FreeTimeCondition = eqx.field(static=True)

    def __init__(
        self,
        ocp: AbstractOptimalControlProblem | PontryaginSystem,
        free_time: bool,
        free_time_condition: FreeTimeCondition = "hamiltonian",
    ):
        self.pmp = ocp if isinstance(ocp, PontryaginSystem) else PontryaginSystem(ocp)
        self.free_time = free_time
        if free_time_condition not in ("hamiltonian", "scaled_hamiltonian"):
            raise ValueError(f"unknown free_time_condition {free_time_condition!r}")
        self.free_time_condition = free_time_condition

    @property
    def n_state(self) -> int:
        return 2 * self.pmp.n_state

    @property
    def n_params(self) -> int:
        return 1 if self.free_time else 0

    @property
    def n_left(self) -> int:
        return self.pmp.n_state

    def final_time(self, p: Float[Array, " n_p"], args: LandingArgs) -> Float[Array, ""]:
        """Return t_f: the parameter for a free final time, else the fixed value in `args`."""
        return p[0] if self.free_time else args.tf

    def rhs(self, tau, y, p, args: LandingArgs):
        return self.final_time(p, args) * self.pmp.canonical_rhs(y)

    def rhs_jacobian(self, tau, y, p, args: LandingArgs):
        tf = self.final_time(p, args)
        if self.free_time:
            rhs, jac = self.pmp.canonical_rhs_and_jacobian(y)
            return tf * jac, rhs[:, None]
        return tf * self.pmp.canonical_jacobian(y), jnp.zeros((y.shape[0], 0), y.dtype)

    def bc_left(self, ya, p, args: LandingArgs):
        return ya[: self.pmp.n_state] - args.x0

    def bc_right(self, yb, p, args: LandingArgs):
        n = self.pmp.n_state
        x, lam = yb[:n], yb[n:]
        conditions = self.pmp.terminal_conditions(x, lam)
        if not self.free_time:
            return conditions
        h = self.pmp.optimal_hamiltonian(x, lam)
        if self.free_time_condition == "scaled_hamiltonian":
            h = p[0] * h
        return jnp.concatenate([conditions, h[None]])
