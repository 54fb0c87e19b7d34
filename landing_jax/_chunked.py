"""`vmap` over a batch in chunks of a few rows, so that per-row intermediates stay in cache.

Why: on CPU a whole-batch `vmap` of the solver's per-path pieces (Jacobian blocks, staircase
factorisation, substitutions) makes every intermediate as large as the batch: tens of
megabytes that each fused loop writes to memory and the next one reads back. The same work as
a loop over chunks of a few rows keeps each chunk's intermediates in cache, and makes each
batched LAPACK call small. On a GPU the whole batch is the parallelism, so there the whole
batch is vmapped (`chunk=None`).
"""

from collections.abc import Callable

import jax
import jax.numpy as jnp
from jax import lax
from jaxtyping import Array, Bool, PyTree


def default_chunk(chunk: int | None | str) -> int | None:
    """Resolve `"auto"`: 4 rows on a CPU backend, the whole batch (None) on others."""
    if chunk == "auto":
        return 4 if jax.default_backend() == "cpu" else None
    if chunk is not None and (not isinstance(chunk, int) or chunk < 1):
        raise ValueError(f"a batch chunk must be a positive int, None or 'auto', not {chunk!r}")
    return chunk


def chunked_vmap(fn: Callable, chunk: int | None) -> Callable:
    """Return `jax.vmap(fn)` computed as a `lax.map` over chunks of `chunk` rows.

    **Arguments:**
    - `fn`: a function of one row (every argument a pytree whose leaves are that row's).
    - `chunk`: rows per chunk; None, or a batch no larger than it, vmaps the whole batch.

    **Returns:**
    A function of batched arguments (the leading axis of every leaf), with `jax.vmap(fn)`'s
    results, row for row. A batch that is not a multiple of `chunk` is padded with copies of
    its last row, whose results are dropped (one traced body, no separate remainder).
    """
    batched = jax.vmap(fn)

    def mapped(*args):
        batch = jax.tree_util.tree_leaves(args)[0].shape[0]
        if chunk is None or batch <= chunk:
            return batched(*args)
        pad = -batch % chunk
        n_chunks = (batch + pad) // chunk

        def split(a):
            if pad:
                a = jnp.concatenate([a, jnp.repeat(a[-1:], pad, axis=0)], axis=0)
            return a.reshape((n_chunks, chunk) + a.shape[1:])

        out = lax.map(lambda c: batched(*c), jax.tree_util.tree_map(split, args))
        return jax.tree_util.tree_map(lambda a: a.reshape((n_chunks * chunk,) + a.shape[2:])[:batch], out)

    return mapped


def update_rows(fn: Callable, chunk: int, mask: Bool[Array, " B"], old: PyTree, *args: PyTree) -> PyTree:
    """Return `old` with each row where `mask` holds replaced by `fn` of that row of `args`.

    Why: a batched Newton iteration that needs a new Jacobian for a few of its rows would pay
    for the whole batch's under `vmap`. Here only the masked rows are computed, `chunk` at a
    time: a `lax.while_loop` over the chunks of the masked rows' indices gathers each chunk's
    arguments, vmaps `fn` over them and scatters the results into `old`, the loop's carry; the
    rows that are not masked are not computed. The work is that of the ceil(count / chunk)
    chunks of masked rows.

    **Arguments:**
    - `fn`: a function of one row (every argument a pytree of that row's leaves) whose result
      has the structure, shapes and dtypes of a row of `old`.
    - `chunk`: rows per chunk.
    - `mask`: (B,) the rows to compute.
    - `old`: a pytree of (B, ...) leaves: the result's rows where `mask` is False.
    - `args`: pytrees of (B, ...) leaves.

    **Returns:**
    A pytree like `old`.
    """
    batch = mask.shape[0]
    count = jnp.sum(mask, dtype=jnp.int32)
    # The masked rows' indices first; the tail of the last chunk (any rows) is dropped.
    order = jnp.argsort(~mask, stable=True).astype(jnp.int32)
    order = jnp.concatenate([order, jnp.zeros(-batch % chunk, jnp.int32)])
    batched = jax.vmap(fn)

    def body(i, acc):
        start = i * chunk
        rows = lax.dynamic_slice(order, (start,), (chunk,))
        keep = start + jnp.arange(chunk) < count
        new = batched(*jax.tree_util.tree_map(lambda a: a[rows], args))
        target = jnp.where(keep, rows, batch)  # out of bounds: dropped
        return jax.tree_util.tree_map(
            lambda o, n: o.at[target].set(n, mode="drop", unique_indices=True), acc, new
        )

    return lax.fori_loop(0, (count + chunk - 1) // chunk, body, old)
