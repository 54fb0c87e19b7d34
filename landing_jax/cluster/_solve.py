"""`solve_many`: a batch too large for one machine, solved in chunks on the workers of a cluster."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from jaxtyping import ArrayLike

from ._default import default_solve
from ._engine import Cluster
from ._tasks import run_unordered
from ._using import using

#: Rows per task by default: large enough that the per-task overhead (milliseconds) and the
#: tails of the batched loops are small against the solve, small enough to balance the load.
DEFAULT_CHUNK_SIZE = 64


def _solve_chunk(index: int, x0: np.ndarray, solve_fn: Callable[..., Any], options: dict[str, Any]):
    """The task: solve one chunk on a worker; return (index, the solution as NumPy arrays)."""
    import jax

    return index, jax.tree.map(np.asarray, solve_fn(x0, **options))


def _checked_x0(x0: ArrayLike) -> np.ndarray:
    x0 = np.asarray(x0)
    if not np.issubdtype(x0.dtype, np.floating):
        x0 = x0.astype(np.float64)
    if x0.ndim == 1:
        x0 = x0[None]
    if x0.ndim != 2 or x0.shape[-1] != 12 or x0.shape[0] == 0:
        raise ValueError(f"x0 must have shape (12,) or (B, 12) with B >= 1, got {np.shape(x0)}")
    return x0


def solve_many(
    x0: ArrayLike,
    *,
    cluster: Cluster | str,
    chunk_size: int = DEFAULT_CHUNK_SIZE,
    solve_fn: Callable[..., Any] | None = None,
    progress: bool = False,
    **options: Any,
):
    """Solve x0 of shape (12,) or (B, 12) on the workers of `cluster`, `chunk_size` rows a task.

    Each chunk is `solve_fn(x0_chunk, **options)` on some worker (default `landing_jax.solve`,
    splitting each chunk into sub-batches as this process would, whichever worker runs it:
    `landing_jax.cluster._default`); a chunk whose worker dies runs again on another. Every
    chunk has `chunk_size` rows (the last is padded with NaN rows, which fail alone as bad input
    and are dropped), so each worker compiles one program. The answers are those of
    `landing_jax.solve` on each chunk: the same bits for the same chunk in any process, but
    not always those of one call on the whole batch (the answers depend on the batch a row is
    solved in, beyond rounding for a few rows: docs/cluster.md).

    **Arguments:**

    - `x0`: the initial states, (12,) or (B, 12); a wrong shape raises ValueError here, bad
      rows (NaN, |theta| near pi/2) fail alone as in `landing_jax.solve`.
    - `cluster`: a `Cluster`, or a spec for `connect` ("local:N", or a scheduler address),
      connected to for this call only.
    - `chunk_size`: rows per task (default 64).
    - `solve_fn`: the function each chunk is solved with (default: `landing_jax.solve`, as
      above); it must return a pytree whose leaves all have the batch as their leading axis.
    - `progress`: a progress bar over the chunks.
    - `options`: passed on to `solve_fn` (e.g. `n_nodes`, `n_times`, `tf_predictor`).

    **Returns:**
    What `solve_fn` returns (for `landing_jax.solve` a `LandingSolution`), for all B rows in
    input order, every leaf a NumPy array (B = 1 for a single state). Memory: about 27 kB per
    path at the default 100 sample times, all in this process.
    """
    import jax
    from tqdm.auto import tqdm

    if chunk_size < 1:
        raise ValueError(f"chunk_size must be at least 1, not {chunk_size}")
    x0 = _checked_x0(x0)
    batch = x0.shape[0]
    solve_fn = default_solve() if solve_fn is None else solve_fn
    if batch <= chunk_size:
        chunks = [x0]
    else:
        n_chunks = -(-batch // chunk_size)
        padded = np.full((n_chunks * chunk_size, 12), np.nan, dtype=x0.dtype)
        padded[:batch] = x0
        chunks = list(padded.reshape(n_chunks, chunk_size, 12))
    parts: list[Any] = [None] * len(chunks)
    with using(cluster) as running, tqdm(total=batch, unit="path", desc="solve", disable=not progress) as bar:
        tasks = [(i, chunk, solve_fn, options) for i, chunk in enumerate(chunks)]
        for index, part in run_unordered(running, _solve_chunk, tasks, "solve"):
            parts[index] = part
            bar.update(min(chunk_size, batch - index * chunk_size))
    return jax.tree.map(lambda *leaves: np.concatenate(leaves)[:batch], *parts)
