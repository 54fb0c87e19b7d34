"""The cubic Hermite interpolant of a collocation solution, its error estimate, and re-meshing."""

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, PyTree

from ._problem import AbstractTwoPointBVP


def hermite_evaluate(
    tau: Float[Array, " N"], y: Float[Array, "N n"], f: Float[Array, "N n"], t: Float[Array, " M"]
):
    """Return (S(t), S'(t)), shapes (M, n) each: the C1 cubic interpolant with S(tau_i) = y_i and
    S'(tau_i) = f_i (the collocation solution's own interpolant). t is clipped to [tau_0, tau_-1]."""
    t = jnp.clip(t, tau[0], tau[-1])
    i = jnp.clip(jnp.searchsorted(tau, t, side="right") - 1, 0, tau.shape[0] - 2)
    h = (tau[i + 1] - tau[i])[:, None]
    s = (t - tau[i])[:, None] / h
    y0, y1, f0, f1 = y[i], y[i + 1], f[i] * h, f[i + 1] * h
    s2, s3 = s * s, s * s * s
    value = (
        (2 * s3 - 3 * s2 + 1) * y0 + (s3 - 2 * s2 + s) * f0 + (-2 * s3 + 3 * s2) * y1 + (s3 - s2) * f1
    )
    slope = ((6 * s2 - 6 * s) * y0 + (3 * s2 - 4 * s + 1) * f0 + (-6 * s2 + 6 * s) * y1
             + (3 * s2 - 2 * s) * f1) / h
    return value, slope


def rms_residuals(
    bvp: AbstractTwoPointBVP, tau, y, p, args: PyTree, f, f_mid, interior
) -> Float[Array, " N-1"]:
    """Return the RMS relative residual of the interpolant on each interval, as solve_bvp does.

    The residual r = S' - rhs(tau, S) is normalised by 1 + |rhs| and integrated over each
    interval by 5-point Lobatto quadrature (the two end points have r = 0 by construction; the
    midpoint residual is 1.5 r_i / h_i for the collocation residual r_i).
    """
    h = jnp.diff(tau)
    tau_mid = 0.5 * (tau[1:] + tau[:-1])
    offset = 0.5 * h * jnp.sqrt(3.0 / 7.0)

    # Both inner Lobatto points of every interval in one evaluation: one traced copy of the
    # RHS instead of two (compile time).
    t = jnp.concatenate([tau_mid + offset, tau_mid - offset])
    s, ds = hermite_evaluate(tau, y, f, t)
    rhs = jax.vmap(bvp.rhs, in_axes=(0, 0, None, None))(t, s, p, args)
    r1, r2 = jnp.split(jnp.sum(((ds - rhs) / (1.0 + jnp.abs(rhs))) ** 2, axis=-1), 2)
    r_mid = jnp.sum((1.5 * interior / h[:, None] / (1.0 + jnp.abs(f_mid))) ** 2, axis=-1)
    return jnp.sqrt(0.5 * (32.0 / 45.0 * r_mid + 49.0 / 90.0 * (r1 + r2)))


def equidistribute(
    tau: Float[Array, " N"], errors: Float[Array, " N-1"], floor: float = 0.1
) -> Float[Array, " N"]:
    """Return a new mesh of the same size on which the predicted errors are equal.

    The residual of Lobatto IIIA scales as h^3, so the mesh density on interval i is taken as
    (errors_i)^(1/3) / h_i, floored at `floor` times its mean so that no region is left bare.
    """
    h = jnp.diff(tau)
    density = jnp.cbrt(jnp.maximum(errors, 0.0)) / h
    density = jnp.where(jnp.isfinite(density), density, 0.0)
    density = jnp.maximum(density, floor * jnp.mean(density) + jnp.finfo(tau.dtype).tiny)
    cumulative = jnp.concatenate([jnp.zeros(1, tau.dtype), jnp.cumsum(density * h)])
    targets = jnp.linspace(0.0, 1.0, tau.shape[0], dtype=tau.dtype) * cumulative[-1]
    new_tau = jnp.interp(targets, cumulative, tau)
    return new_tau.at[0].set(tau[0]).at[-1].set(tau[-1])
