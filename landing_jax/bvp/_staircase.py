"""LU factorisation with partial pivoting of the almost block diagonal (staircase) Newton matrix.

The matrix has the rows bc_left (q_a x m) on z_0, then per interval [S_i | R_i] (m x 2m) on
(z_i, z_{i+1}), then bc_right (q_b x m) on z_{N-1}, with q_a + q_b = m. Elimination runs left to
right in a `lax.scan`: panel i stacks the q_a rows carried from the previous panel (which act on
z_i alone) on top of [S_i | R_i]; LU with partial pivoting over the (q_a + m) x m left part
eliminates z_i, and the q_a rows left over act on z_{i+1} alone: the next carry. Pivoting is over
every row with a nonzero in the column, so this is Gaussian elimination with partial pivoting on
the whole matrix, in O(N m^3) time. Unlike condensing or shooting-style elimination it stays
stable for Hamiltonian systems, which grow in both time directions.

A factorisation is kept and reused for many right-hand sides (chord Newton steps). On a CPU the
solvers run both steps as compiled kernels (`_kernel`, `kernel=True`), the same elimination in
one call per batch; this jnp/LAPACK version is the portable one, the GPU's, and the one JAX
differentiates (`_implicit`).
"""

from collections.abc import Callable
from typing import NamedTuple

import equinox as eqx
import jax.numpy as jnp
from jax import lax
from jaxtyping import Array, Float, Int

from . import _kernel, _lapack
from ._collocation import JacobianBlocks, node_jacobians


class StaircaseLU(eqx.Module):
    """The factors of one almost block diagonal matrix (one path)."""

    panel_lu: Float[Array, "N-1 qa+m m"]  # packed L (unit lower) and U of each left panel
    panel_perm: Int[Array, "N-1 qa+m"]  # row permutation of each panel
    upper_right: Float[Array, "N-1 m m"]  # L11^-1 (P R)_top: the coupling of z_i to z_{i+1}
    final_lu: Float[Array, "m m"]  # the last m x m block: carried rows over bc_right
    final_perm: Int[Array, " m"]

    def min_pivot_ratio(self) -> Float[Array, ""]:
        """Return min |U_jj| / max |U_jj| over all pivots (0 for a singular matrix)."""
        m = self.final_lu.shape[0]
        diag = jnp.concatenate(
            [
                jnp.abs(jnp.diagonal(self.panel_lu[:, :m, :], axis1=-2, axis2=-1)).ravel(),
                jnp.abs(jnp.diagonal(self.final_lu)),
            ]
        )
        return jnp.min(diag) / jnp.maximum(jnp.max(diag), jnp.finfo(diag.dtype).tiny)


class _Ops(NamedTuple):
    lu: Callable
    lower_unit_solve: Callable  # L x = b, b a matrix
    upper_solve: Callable  # U x = b, b a matrix


def _plain_lower_unit_solve(a, b):
    return lax.linalg.triangular_solve(a, b, left_side=True, lower=True, unit_diagonal=True)


def _plain_upper_solve(a, b):
    return lax.linalg.triangular_solve(a, b, left_side=True, lower=False)


_PLAIN = _Ops(lax.linalg.lu, _plain_lower_unit_solve, _plain_upper_solve)
_CHUNKED = _Ops(_lapack.lu, _lapack.lower_unit_solve, _lapack.upper_solve)


def factor(blocks: JacobianBlocks, chunked: bool = False, kernel: bool = False) -> StaircaseLU:
    """Return the LU factors of the staircase matrix `blocks` (one path).

    `chunked=True` makes the batched LAPACK calls of a vmapped factorisation small enough to
    be safe on several host devices (`landing_jax.bvp._lapack`); `kernel=True` runs the same
    elimination as one compiled CPU call (`landing_jax.bvp._kernel`, no LAPACK call). Neither
    can be differentiated.
    """
    if kernel:
        return StaircaseLU(*_kernel.factor(blocks))
    ops = _CHUNKED if chunked else _PLAIN
    q_a, m = blocks.bc_left.shape

    def eliminate(carry, panel):
        s, r = panel
        lu, _, perm = ops.lu(jnp.concatenate([carry, s], axis=0))
        right = jnp.concatenate([jnp.zeros((q_a, m), r.dtype), r], axis=0)[perm]
        upper_right = ops.lower_unit_solve(lu[:m], right[:m])
        next_carry = right[m:] - lu[m:] @ upper_right
        return next_carry, (lu, perm, upper_right)

    carry, (panel_lu, panel_perm, upper_right) = lax.scan(
        eliminate, blocks.bc_left, (blocks.left, blocks.right)
    )
    final_lu, _, final_perm = ops.lu(jnp.concatenate([carry, blocks.bc_right], axis=0))
    return StaircaseLU(panel_lu, panel_perm, upper_right, final_lu, final_perm)


def factor_collocation(bvp, tau, y, p, args) -> StaircaseLU:
    """Return `factor(_collocation.jacobian(bvp, tau, y, p, args, res, exact_midpoint=False),
    kernel=True)` (one path; to rounding), with the blocks built inside the compiled kernel
    from the RHS Jacobians at the nodes: the block arrays are never stored."""
    jy, jp, bc_left, bc_right = node_jacobians(bvp, tau, y, p, args)
    return StaircaseLU(*_kernel.factor_collocation(bc_left, jy, jp, tau, bc_right))


def solve(
    lu: StaircaseLU,
    b_left: Float[Array, " qa"],
    b_interior: Float[Array, "N-1 m"],
    b_right: Float[Array, " qb"],
    chunked: bool = False,
    kernel: bool = False,
) -> Float[Array, "N m"]:
    """Return z (N, m) solving the factorised staircase system for one right-hand side
    (`chunked` and `kernel` as for `factor`; either factorisation works with either solve)."""
    if kernel:
        return _kernel.solve(lu, b_left, b_interior, b_right)
    ops = _CHUNKED if chunked else _PLAIN
    m = lu.final_lu.shape[0]

    def _lower_unit_solve(a, b):
        return ops.lower_unit_solve(a, b[:, None])[:, 0]

    def _upper_solve(a, b):
        return ops.upper_solve(a, b[:, None])[:, 0]

    def forward(carry, panel):
        panel_lu, perm, b = panel
        s = jnp.concatenate([carry, b])[perm]
        top = _lower_unit_solve(panel_lu[:m], s[:m])
        return s[m:] - panel_lu[m:] @ top, top

    carry, tops = lax.scan(forward, b_left, (lu.panel_lu, lu.panel_perm, b_interior))
    rhs = jnp.concatenate([carry, b_right])[lu.final_perm]
    z_last = _upper_solve(lu.final_lu, _lower_unit_solve(lu.final_lu, rhs))

    def backward(z_next, panel):
        panel_lu, upper_right, top = panel
        z = _upper_solve(panel_lu[:m], top - upper_right @ z_next)
        return z, z

    _, z = lax.scan(backward, z_last, (lu.panel_lu, lu.upper_right, tops), reverse=True)
    return jnp.concatenate([z, z_last[None]], axis=0)
