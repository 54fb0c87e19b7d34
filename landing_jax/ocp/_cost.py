"""The cost of a Pontryagin extremal, by quadrature on its collocation interpolant.

The collocation solution is a C^1 cubic Hermite interpolant y(tau) = (x, lambda) on [0, 1]
(time scaled by t_f), so the running cost L(x, u*(x, lambda)) is integrated on it, by 3-point
Gauss-Legendre on each mesh interval (order 6, above the interpolant's own order 4).
"""

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..bvp import hermite_evaluate
from ._pmp import PontryaginSystem

# NumPy float64, cast to the solve's dtype at use: a jnp array made at import would take the
# precision in force at import (float32 unless the user enabled x64 before importing).
_GAUSS_NODES = np.array([-0.7745966692414834, 0.0, 0.7745966692414834])
_GAUSS_WEIGHTS = np.array([5.0, 8.0, 5.0]) / 9.0


def _running_cost(pmp: PontryaginSystem, y):
    x, lam = y[:12], y[12:]
    return pmp.ocp.running_cost(x, pmp.optimal_control(x, lam))


def interval_integrals(pmp: PontryaginSystem, tau: Float[Array, " N"], y: Float[Array, "N 24"],
                       f: Float[Array, "N 24"], a: Float[Array, " K"],
                       b: Float[Array, " K"]) -> Float[Array, " K"]:
    """Return int_a^b L dtau (K,) for each pair (a, b) inside one mesh interval, by 3-point
    Gauss-Legendre on the Hermite interpolant of nodes `tau`, values `y` and slopes `f`."""
    mid, half = 0.5 * (a + b), 0.5 * (b - a)
    nodes = mid[:, None] + half[:, None] * _GAUSS_NODES.astype(tau.dtype)
    values = hermite_evaluate(tau, y, f, nodes.ravel())[0]
    running = jax.vmap(lambda z: _running_cost(pmp, z))(values).reshape(nodes.shape)
    return half * (running @ _GAUSS_WEIGHTS.astype(tau.dtype))


def path_cost(pmp: PontryaginSystem, tau: Float[Array, " N"], y: Float[Array, "N 24"],
              f: Float[Array, "N 24"], tf: Float[Array, ""]) -> Float[Array, ""]:
    """Return the cost t_f * int_0^1 L(x, u*) dtau of one extremal (a scalar)."""
    return tf * jnp.sum(interval_integrals(pmp, tau, y, f, tau[:-1], tau[1:]))


def cost_to_go(pmp: PontryaginSystem, tau: Float[Array, " N"], y: Float[Array, "N 24"],
               f: Float[Array, "N 24"], tf: Float[Array, ""], s: Float[Array, " M"]) -> Float[Array, " M"]:
    """Return the remaining cost V(x(s t_f)) = t_f * int_s^1 L dtau at scaled times s (M,)."""
    pieces = interval_integrals(pmp, tau, y, f, tau[:-1], tau[1:])
    after = jnp.concatenate([jnp.cumsum(pieces[::-1])[::-1], jnp.zeros(1, tau.dtype)])
    i = jnp.clip(jnp.searchsorted(tau, s, side="right") - 1, 0, tau.shape[0] - 2)
    head = interval_integrals(pmp, tau, y, f, s, tau[i + 1])
    return tf * (head + after[i + 1])
