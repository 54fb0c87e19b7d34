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
