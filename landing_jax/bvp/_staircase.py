"""LU factorisation with partial pivoting of the almost block diagonal (staircase) Newton matrix.

The matrix has the rows bc_left (q_a x m) on z_0, then per interval [S_i | R_i] (m x 2m) on
(z_i, z_{i+1}), then bc_right (q_b x m) on z_{N-1}, with q_a + q_b = m. Elimination runs left to
right in a `lax.scan`: panel i stacks the q_a rows carried from the previous panel (which act on
z_i alone) on top of [S_i | R_i]; LU with partial pivoting over the (q_a + m) x m left part
eliminates z_i, and the q_a rows left over act on z_{i+1} alone: the next carry. Pivoting is over
every row with a nonzero in the column, so this is Gaussian elimination with partial pivoting on
the whole matrix, in O(N m^3) time. Unlike condensing or shooting-style elimination it stays
stable for Hamiltonian systems, which grow in both time directions.

A factorisation is kept and reused for many right-hand sides (chord Newton steps). For a batch,
`factor_batch` stores the factors with the batch as the last (vector) axis and `solve_batch`
runs the substitutions as unrolled column sweeps over that axis: each operation then works on a
whole batch at once, which on CPU is several times faster than per-path triangular-solve calls.
"""

from collections.abc import Callable
from typing import NamedTuple

import equinox as eqx
import jax.numpy as jnp
from jax import lax
from jaxtyping import Array, Float, Int

from . import _kernel, _lapack
from ._collocation import JacobianBlocks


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


class BatchedStaircaseLU(eqx.Module):
    """The factors of B staircase matrices, laid out for `solve_batch`: the batch is the last
    (vector) axis and every matrix is stored column by column, `a[..., k, i, b] = A_b[i, k]`,
    so that each substitution step reads one contiguous slab."""

    perm: Int[Array, "N-1 qa+m B"]
    lower: Float[Array, "N-1 m m B"]  # strictly lower part of L11, columns first
    lower_bottom: Float[Array, "N-1 m qa B"]  # L21, columns first
    upper_strict: Float[Array, "N-1 m m B"]  # strictly upper part of U, columns first
    upper_inv_diag: Float[Array, "N-1 m B"]
    upper_right: Float[Array, "N-1 m m B"]  # columns first
    final_perm: Int[Array, "m B"]
    final_lower: Float[Array, "m m B"]
    final_upper_strict: Float[Array, "m m B"]
    final_inv_diag: Float[Array, "m B"]
    min_pivot_ratio: Float[Array, " B"]

    def select(self, mask, other: "BatchedStaircaseLU") -> "BatchedStaircaseLU":
        """Return, per path, these factors where `mask` (B,) is True and `other`'s elsewhere."""
        import jax

        return jax.tree_util.tree_map(lambda a, b: jnp.where(mask, a, b), self, other)


def _split_lu(lu):
    m = lu.shape[-1]
    square = lu[..., :m, :]
    lower = jnp.tril(square, -1)
    upper_strict = jnp.triu(square, 1)
    diag = jnp.diagonal(square, axis1=-2, axis2=-1)
    return lower, upper_strict, 1.0 / diag, diag


def _columns_batch_last(a):
    """(B, ..., rows, cols) -> (..., cols, rows, B)."""
    return jnp.moveaxis(jnp.swapaxes(a, -1, -2), 0, -1)


def factor_batch(blocks: JacobianBlocks) -> BatchedStaircaseLU:
    """Return the factors of a batch of staircase matrices (`blocks` leaves have a leading B axis)."""
    import jax

    lu = jax.vmap(factor)(blocks)
    m = lu.final_lu.shape[-1]
    lower, upper_strict, inv_diag, diag = _split_lu(lu.panel_lu)
    f_lower, f_upper, f_inv, f_diag = _split_lu(lu.final_lu)
    all_diag = jnp.abs(jnp.concatenate([diag.reshape(diag.shape[0], -1), f_diag], axis=1))
    ratio = jnp.min(all_diag, axis=1) / jnp.maximum(jnp.max(all_diag, axis=1), jnp.finfo(diag.dtype).tiny)
    last = lambda a: jnp.moveaxis(a, 0, -1)  # noqa: E731
    return BatchedStaircaseLU(
        perm=last(lu.panel_perm),
        lower=_columns_batch_last(lower),
        lower_bottom=_columns_batch_last(lu.panel_lu[:, :, m:, :]),
        upper_strict=_columns_batch_last(upper_strict),
        upper_inv_diag=last(inv_diag),
        upper_right=_columns_batch_last(lu.upper_right),
        final_perm=last(lu.final_perm),
        final_lower=_columns_batch_last(f_lower),
        final_upper_strict=_columns_batch_last(f_upper),
        final_inv_diag=last(f_inv),
        min_pivot_ratio=ratio,
    )


def _matvec(columns, v):
    """Return A v for A stored columns first (k, i, B) and v (k, B)."""
    out = columns[0] * v[0]
    for k in range(1, v.shape[0]):
        out = out + columns[k] * v[k]
    return out


def _forward_sweep(lower, t):
    """Solve (I + lower) x = t; lower strictly lower, columns first (m, m, B); t (m, B)."""
    for k in range(t.shape[0] - 1):
        t = t - lower[k] * t[k]
    return t


def _backward_sweep(upper_strict, inv_diag, t):
    """Solve (diag + upper_strict) x = t; upper_strict columns first (m, m, B); t (m, B).

    Row k is final when column k is eliminated (later steps touch rows < k only), so the
    division by the diagonal is applied once at the end.
    """
    for k in reversed(range(1, t.shape[0])):
        t = t - upper_strict[k] * (t[k] * inv_diag[k])
    return t * inv_diag


def solve_batch(
    lu: BatchedStaircaseLU,
    b_left: Float[Array, "B qa"],
    b_interior: Float[Array, "B N-1 m"],
    b_right: Float[Array, "B qb"],
) -> Float[Array, "B N m"]:
    """Return z (B, N, m) solving each factorised staircase system of the batch."""
    m = lu.final_lower.shape[0]

    def forward(carry, panel):
        perm, lower, lower_bottom, b = panel
        s = jnp.take_along_axis(jnp.concatenate([carry, b], axis=0), perm, axis=0)
        top = _forward_sweep(lower, s[:m])
        return s[m:] - _matvec(lower_bottom, top), top

    carry, tops = lax.scan(
        forward, b_left.T, (lu.perm, lu.lower, lu.lower_bottom, jnp.moveaxis(b_interior, 0, -1))
    )
    rhs = jnp.take_along_axis(jnp.concatenate([carry, b_right.T], axis=0), lu.final_perm, axis=0)
    z_last = _backward_sweep(
        lu.final_upper_strict, lu.final_inv_diag, _forward_sweep(lu.final_lower, rhs)
    )

    def backward(z_next, panel):
        upper_strict, inv_diag, upper_right, top = panel
        z = _backward_sweep(upper_strict, inv_diag, top - _matvec(upper_right, z_next))
        return z, z

    _, z = lax.scan(
        backward, z_last, (lu.upper_strict, lu.upper_inv_diag, lu.upper_right, tops), reverse=True
    )
    return jnp.moveaxis(jnp.concatenate([z, z_last[None]], axis=0), -1, 0)
