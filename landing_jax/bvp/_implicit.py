"""Derivatives of a converged collocation solution by the implicit function theorem.

A solution z = (y, p) on a fixed mesh solves G(z, theta) = 0, where theta are the array leaves
of the problem (model parameters) and of its per-path data `args` (e.g. the initial state).
Its derivative is dz = -G_z^-1 G_theta dtheta: one exact Newton matrix, factorised once, and
one staircase solve per tangent. Nothing is differentiated through Newton iterations, so the
forward solve may be anything (while loops, chord steps, homotopies) as long as it converged.

The tangent map is linear and built from scans, gathers and triangular solves, so JAX
transposes it: `jax.grad` works as well as `jax.jvp`.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, PyTree

from ._collocation import JacobianBlocks, jacobian, residual, residual_vector
from ._problem import AbstractTwoPointBVP
from ._staircase import factor, solve


def implicit_solution(
    bvp: AbstractTwoPointBVP,
    tau: Float[Array, " N"],
    y: Float[Array, "N n"],
    p: Float[Array, " n_p"],
    args: PyTree,
    valid: Bool[Array, ""] | bool = True,
) -> tuple[Float[Array, "N n"], Float[Array, " n_p"]]:
    """Return (y, p) unchanged, differentiable with respect to the arrays in `bvp` and `args`.

    (y, p) must be a converged collocation solution on the mesh `tau` (one path; vmap for a
    batch). Where `valid` is False (a failed path) the derivative is zero instead of whatever a
    singular Newton matrix would give, so a failed row cannot poison gradients of shared
    parameters. The mesh is held fixed: this is the derivative of the discrete solution.
    """
    y, p = jax.lax.stop_gradient((y, p))
    theta, static = eqx.partition((bvp, args), eqx.is_inexact_array)
    return _implicit(static, tau, y, p, theta, jnp.asarray(valid))


# `static` is a pytree of non-array leaves (functions, ints, shapes): it is not differentiated.
_implicit = jax.custom_jvp(lambda static, tau, y, p, theta, valid: (y, p), nondiff_argnums=(0,))


@_implicit.defjvp
def _implicit_jvp(static, primals, tangents):
    tau, y, p, theta, valid = primals
    d_theta = tangents[3]
    n_params = p.shape[0]

    def residual_of(theta_):
        bvp_, args_ = eqx.combine(theta_, static)
        return residual(bvp_, tau, y, p, args_)

    bvp, args = eqx.combine(theta, static)
    res, d_res = jax.jvp(residual_of, (theta,), (d_theta,))
    d_res = residual_vector(d_res, n_params)  # linear: the block layout of the tangent
    blocks = jacobian(bvp, tau, y, p, args, res, exact_midpoint=True)
    blocks = _where_blocks(valid, blocks, _trivial_blocks(blocks))
    d_res = jax.tree.map(lambda r: jnp.where(valid, -r, 0.0), d_res)
    dz = solve(factor(blocks), *d_res)
    n = y.shape[1]
    return (y, p), (dz[:, :n], dz[0, n:])


def _where_blocks(mask, a: JacobianBlocks, b: JacobianBlocks) -> JacobianBlocks:
    ok = mask & jnp.all(jnp.array([jnp.all(jnp.isfinite(leaf)) for leaf in jax.tree.leaves(a)]))
    return jax.tree.map(lambda u, v: jnp.where(ok, u, v), a, b)


def _trivial_blocks(like: JacobianBlocks) -> JacobianBlocks:
    """The (nonsingular) collocation matrix of z' = 0 with the first q_a components fixed at
    tau = 0 and the others at tau = 1: a harmless stand-in for a failed path's matrix."""
    q_a, m = like.bc_left.shape
    dtype = like.left.dtype
    eye = jnp.eye(m, dtype=dtype)
    n_int = like.left.shape[0]
    return JacobianBlocks(
        bc_left=eye[:q_a],
        left=jnp.broadcast_to(-eye, (n_int, m, m)),
        right=jnp.broadcast_to(eye, (n_int, m, m)),
        bc_right=eye[q_a:],
    )
