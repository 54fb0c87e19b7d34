"""3-stage Lobatto IIIA collocation (cubic C1 interpolant, Simpson's rule): the scheme of bvp4c
and scipy's solve_bvp.

On a mesh tau_0 < ... < tau_{N-1} with h_i = tau_{i+1} - tau_i, the unknowns are y_i = y(tau_i)
and the parameters p. The collocation residual of interval i is
    y_mid = (y_i + y_{i+1}) / 2 - h_i (f_{i+1} - f_i) / 8,
    r_i   = y_{i+1} - y_i - h_i (f_i + 4 f(tau_mid, y_mid) + f_{i+1}) / 6.
All functions here act on one path; the solver vmaps them over the batch.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, PyTree

from ._problem import AbstractTwoPointBVP


class Residual(eqx.Module):
    """The nonlinear residual of the collocation system, with the values it was built from."""

    bc_left: Float[Array, " n_left"]
    interior: Float[Array, "N-1 n"]
    bc_right: Float[Array, " n_right"]
    f: Float[Array, "N n"]
    f_mid: Float[Array, "N-1 n"]
    y_mid: Float[Array, "N-1 n"]


class JacobianBlocks(eqx.Module):
    """The Newton matrix in almost block diagonal form, for unknowns z_i = (y_i, p), m = n + n_p.

    Rows: bc_left (n_left x m, acting on z_0); for each interval i the m rows
    [left_i | right_i] acting on (z_i, z_{i+1}) (the last n_p rows say p_{i+1} - p_i = 0);
    bc_right (n_right x m, acting on z_{N-1}).
    """

    bc_left: Float[Array, "n_left m"]
    left: Float[Array, "N-1 m m"]
    right: Float[Array, "N-1 m m"]
    bc_right: Float[Array, "n_right m"]


def _rhs_on(bvp, tau, y, p, args):
    return jax.vmap(bvp.rhs, in_axes=(0, 0, None, None))(tau, y, p, args)


def midpoints(tau, y, f):
    """Return (tau_mid, y_mid): interval midpoints and the cubic interpolant there."""
    h = jnp.diff(tau)[:, None]
    tau_mid = 0.5 * (tau[1:] + tau[:-1])
    y_mid = 0.5 * (y[1:] + y[:-1]) - 0.125 * h * (f[1:] - f[:-1])
    return tau_mid, y_mid


def residual(
    bvp: AbstractTwoPointBVP, tau: Float[Array, " N"], y: Float[Array, "N n"], p, args: PyTree
) -> Residual:
    """Return the collocation residual of (y, p) on the mesh tau."""
    f = _rhs_on(bvp, tau, y, p, args)
    tau_mid, y_mid = midpoints(tau, y, f)
    f_mid = _rhs_on(bvp, tau_mid, y_mid, p, args)
    h = jnp.diff(tau)[:, None]
    interior = y[1:] - y[:-1] - h / 6.0 * (f[:-1] + 4.0 * f_mid + f[1:])
    return Residual(
        bc_left=bvp.bc_left(y[0], p, args),
        interior=interior,
        bc_right=bvp.bc_right(y[-1], p, args),
        f=f,
        f_mid=f_mid,
        y_mid=y_mid,
    )


def residual_vector(res: Residual, n_params: int):
    """Return the residual in the solver's block layout: (bc_left, interior (N-1, m), bc_right)."""
    pad = jnp.zeros(res.interior.shape[:-1] + (n_params,), res.interior.dtype)
    return res.bc_left, jnp.concatenate([res.interior, pad], axis=-1), res.bc_right


def jacobian(
    bvp: AbstractTwoPointBVP,
    tau: Float[Array, " N"],
    y: Float[Array, "N n"],
    p,
    args: PyTree,
    res: Residual,
    exact_midpoint: bool = True,
) -> JacobianBlocks:
    """Return the Newton matrix of the collocation system at (y, p) in block form.

    With `exact_midpoint=False` the RHS Jacobian at each midpoint is approximated by the mean of
    its neighbours' (an O(h^2) change that halves the Jacobian evaluations; fine for a chord
    Newton method, whose fixed point is the exact collocation solution either way).
    """
    n, n_p = bvp.n_state, bvp.n_params
    dtype = y.dtype
    jac_fn = jax.vmap(bvp.rhs_jacobian, in_axes=(0, 0, None, None))
    jy, jp, bc_left, bc_right = node_jacobians(bvp, tau, y, p, args)
    if exact_midpoint:
        tau_mid = 0.5 * (tau[1:] + tau[:-1])
        jy_mid, jp_mid = jac_fn(tau_mid, res.y_mid, p, args)
    else:
        jy_mid = 0.5 * (jy[1:] + jy[:-1])
        jp_mid = 0.5 * (jp[1:] + jp[:-1])
    h = jnp.diff(tau)[:, None, None]
    eye = jnp.eye(n, dtype=dtype)
    # d y_mid / d y_i = I/2 + h J_i / 8, d y_mid / d y_{i+1} = I/2 - h J_{i+1} / 8.
    d_left = -eye - h / 6.0 * (jy[:-1] + 4.0 * jy_mid @ (0.5 * eye + 0.125 * h * jy[:-1]))
    d_right = eye - h / 6.0 * (jy[1:] + 4.0 * jy_mid @ (0.5 * eye - 0.125 * h * jy[1:]))
    dp_mid = jp_mid - 0.125 * h * (jy_mid @ (jp[1:] - jp[:-1]))
    d_param = -h / 6.0 * (jp[:-1] + 4.0 * dp_mid + jp[1:])
    n_int = tau.shape[0] - 1
    zeros_np_n = jnp.zeros((n_int, n_p, n), dtype)
    eye_p = jnp.broadcast_to(jnp.eye(n_p, dtype=dtype), (n_int, n_p, n_p))
    left = jnp.concatenate(
        [
            jnp.concatenate([d_left, d_param], axis=-1),
            jnp.concatenate([zeros_np_n, -eye_p], axis=-1),
        ],
        axis=-2,
    )
    right = jnp.concatenate(
        [
            jnp.concatenate([d_right, jnp.zeros((n_int, n, n_p), dtype)], axis=-1),
            jnp.concatenate([zeros_np_n, eye_p], axis=-1),
        ],
        axis=-2,
    )
    return JacobianBlocks(bc_left=bc_left, left=left, right=right, bc_right=bc_right)


def node_jacobians(bvp: AbstractTwoPointBVP, tau: Float[Array, " N"], y: Float[Array, "N n"], p, args: PyTree):
    """Return what `jacobian(..., exact_midpoint=False)` is built from: the RHS Jacobians at
    the nodes, jy (N, n, n) and jp (N, n, n_p), and the boundary rows bc_left (n_left, m) and
    bc_right (n_right, m)."""
    jy, jp = jax.vmap(bvp.rhs_jacobian, in_axes=(0, 0, None, None))(tau, y, p, args)
    ja_y, ja_p = jax.jacfwd(bvp.bc_left, argnums=(0, 1))(y[0], p, args)
    jb_y, jb_p = jax.jacfwd(bvp.bc_right, argnums=(0, 1))(y[-1], p, args)
    return jy, jp, jnp.concatenate([ja_y, ja_p], axis=-1), jnp.concatenate([jb_y, jb_p], axis=-1)
