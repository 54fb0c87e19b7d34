"""The optimal control problem: dynamics, running cost, terminal constraint."""

import abc
from typing import ClassVar

import equinox as eqx
from jaxtyping import Array, Float


class AbstractOptimalControlProblem(eqx.Module):
    """min over (u, t_f) of the integral of L(x, u) dt subject to x' = f(x, u), x(0) = x0,
    g(x(t_f)) = 0, with unconstrained controls.

    Subclasses define `dynamics`, `running_cost`, `terminal_constraint` and the sizes below.
    Everything Pontryagin's principle needs (Hamiltonian, optimal control, costate equation,
    transversality) is derived from these three functions by autodiff in `PontryaginSystem`.
    """

    n_state: eqx.AbstractVar[int]
    n_control: eqx.AbstractVar[int]
    n_terminal: eqx.AbstractVar[int]
    # True when f is affine and L quadratic in u: then u* = argmin_u H is one exact Newton step.
    control_affine_quadratic: eqx.AbstractVar[bool]
    # True when g is affine in x: then dg/dx is constant, and the transversality condition is
    # N0^T lambda with the null basis N0 at the terminal state (no projection onto the null
    # space of dg/dx at x, whose unrolled solve is a large part of every compiled program).
    linear_terminal_constraint: ClassVar[bool] = False

    @abc.abstractmethod
    def dynamics(self, x: Float[Array, " n"], u: Float[Array, " m"]) -> Float[Array, " n"]:
        """Return x' = f(x, u)."""

    @abc.abstractmethod
    def running_cost(self, x: Float[Array, " n"], u: Float[Array, " m"]) -> Float[Array, ""]:
        """Return L(x, u)."""

    @abc.abstractmethod
    def terminal_constraint(self, x: Float[Array, " n"]) -> Float[Array, " k"]:
        """Return g(x); the terminal set is g(x) = 0."""

    @abc.abstractmethod
    def terminal_state(self) -> Float[Array, " n"]:
        """Return a point of the terminal set that is an equilibrium (the origin of space marching)."""

    def reference_control(self, x: Float[Array, " n"]) -> Float[Array, " m"]:
        """Return the point u* is expanded around (the exact Newton step starts here)."""
        import jax.numpy as jnp

        return jnp.zeros(self.n_control, dtype=x.dtype)
