"""LU and triangular solves whose batched LAPACK calls hold at most `CHUNK` matrices each.

Why: jaxlib's CPU LAPACK kernels (jax 0.10) split a batched call into pieces on XLA's intra-op
thread pool, one per thread, and block their own pool thread until the pieces are done. When as
many such calls run at once as the pool has threads (one per host device, with two host devices
on two cores), every thread waits for pieces that no free thread is left to run: a deadlock.
A call of a few matrices is not split, runs inline and never waits. So under `vmap` these
functions make the call a `lax.scan` over sub-batches of `CHUNK` matrices (the remainder in one
last call), which is safe on any number of host devices. On one device the whole-batch call is
faster (the pieces run on both cores), so the solvers use these only when asked
(`LapackStaircase(chunked=True)`, which `landing_jax.solve` picks on a CPU where several
programs run at once, `landing_jax.pipeline._execution.for_concurrency`).

Unbatched, they are the `lax.linalg` calls themselves. They are for forward solves only:
`custom_vmap` functions have no transpose rule, so code that JAX differentiates (the implicit
derivatives) calls `lax.linalg` directly.
"""

import jax
import jax.numpy as jnp
from jax import lax
from jax.custom_batching import custom_vmap

# jaxlib 0.10 runs LU calls of up to 4 matrices of the staircase panels' size inline (larger ones
# are split); `tests/test_lapack.py` checks the absence of a deadlock on two host devices.
CHUNK = 4


def _chunked(fn, args, batch):
    """fn over the leading axis of every array in `args`, `CHUNK` rows per call."""
    whole = (batch // CHUNK) * CHUNK
    out = None
    if whole:
        chunks = jax.tree.map(lambda a: a[:whole].reshape((-1, CHUNK) + a.shape[1:]), args)
        out = lax.map(lambda xs: jax.vmap(fn)(*xs), chunks)
        out = jax.tree.map(lambda a: a.reshape((whole,) + a.shape[2:]), out)
    if whole < batch:
        rest = jax.vmap(fn)(*jax.tree.map(lambda a: a[whole:], args))
        out = rest if out is None else jax.tree.map(lambda a, b: jnp.concatenate([a, b]), out, rest)
    return out


def _broadcast(args, batched, batch):
    return tuple(a if b else jnp.broadcast_to(a, (batch,) + a.shape) for a, b in zip(args, batched))


@custom_vmap
def lu(a):
    """`lax.linalg.lu(a)` of one matrix: (packed LU, pivots, permutation)."""
    return tuple(lax.linalg.lu(a))


@lu.def_vmap
def _lu_vmap(axis_size, in_batched, a):
    (a,) = _broadcast((a,), in_batched, axis_size)
    return tuple(_chunked(lambda a: tuple(lax.linalg.lu(a)), (a,), axis_size)), (True, True, True)


def _make_triangular_solve(lower: bool, unit_diagonal: bool):
    def one(a, b):
        return lax.linalg.triangular_solve(a, b, left_side=True, lower=lower, unit_diagonal=unit_diagonal)

    solve = custom_vmap(one)

    @solve.def_vmap
    def _vmap(axis_size, in_batched, a, b):
        a, b = _broadcast((a, b), in_batched, axis_size)
        return _chunked(one, (a, b), axis_size), True

    return solve


lower_unit_solve = _make_triangular_solve(lower=True, unit_diagonal=True)
lower_unit_solve.__doc__ = "Solve L x = b (b a matrix) for the unit lower triangle L of `a`."
upper_solve = _make_triangular_solve(lower=False, unit_diagonal=False)
upper_solve.__doc__ = "Solve U x = b (b a matrix) for the upper triangle U of `a`."
