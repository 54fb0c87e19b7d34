"""Feedbacks with a state of their own: u = control(x, s), s' = rate(x, s, u), s(0) = init(x0).

A state feedback u = pi(x) is the special case with no state. The closed-loop simulator flies
either: it integrates the controller's state s with the plant's x, so an observer or an
estimator inside the controller sees only what the controller itself computes (x and its own
u), never the plant's parameters.
"""

import abc
from collections.abc import Callable

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float


class AbstractDynamicFeedback(eqx.Module):
    """A controller with an internal state s (p,), flown by `ClosedLoopSimulator` like a policy."""

    @abc.abstractmethod
    def init(self, x0: Float[Array, " n"]) -> Float[Array, " p"]:
        """Return the controller's state at t = 0, given the initial state x0."""

    @abc.abstractmethod
    def control(self, x: Float[Array, " n"], s: Float[Array, " p"]) -> Float[Array, " m"]:
        """Return the control applied at the plant's state x and the controller's state s."""

    @abc.abstractmethod
    def rate(self, x: Float[Array, " n"], s: Float[Array, " p"], u: Float[Array, " m"]) -> Float[Array, " p"]:
        """Return ds/dt, given the control u = control(x, s) that was applied."""


class StaticFeedback(AbstractDynamicFeedback):
    """A state feedback u = pi(x) seen as a dynamic one with an empty state."""

    policy: Callable

    def init(self, x0):
        return jnp.zeros((0,), x0.dtype)

    def control(self, x, s):
        return self.policy(x)

    def rate(self, x, s, u):
        return s


def as_dynamic(policy) -> AbstractDynamicFeedback:
    """Return `policy` itself if it has a state, else a `StaticFeedback` around it."""
    return policy if isinstance(policy, AbstractDynamicFeedback) else StaticFeedback(policy)
