"""`solve`: the paper's method end to end, for one state or a batch."""

import dataclasses

import jax
import jax.numpy as jnp
from jax.sharding import Mesh
from jaxtyping import ArrayLike

from .._batching import _validated_x0, bucket_size, pad_nan_rows, pad_rows
from .._concurrent import default_workers, map_concurrently
from ._cascade import run_full, solve_cascade
from ._pipeline import LandingPipeline, _resolve_pipeline
from ._sharding import at_once, batch_mesh
from ._solution import LandingSolution

#: `solve` splits a batch into concurrent sub-batches only where each has at least this many
#: rows: smaller programs gain little from the overlap and compile another batch size.
MIN_PART_ROWS = 16


def part_count(batch: int, workers: int) -> int:
    """Return the number of concurrent sub-batches `solve` splits a padded batch of `batch`
    rows into: `workers`, or fewer where the sub-batches would hold under `MIN_PART_ROWS`."""
    return max(1, min(workers, batch // MIN_PART_ROWS))


def solve_parts(pipeline: LandingPipeline, x0, mesh: Mesh | None, workers: int) -> LandingSolution:
    """Return `solve_cascade(pipeline, x0, mesh)`, computed as `part_count(B, workers)`
    sub-batches of equal size (the last padded with NaN rows, which fail alone as bad input and
    cost little) that run at once in host threads (`map_concurrently`)."""
    batch = x0.shape[0]
    parts = part_count(batch, workers)
    if parts == 1:
        return solve_cascade(pipeline, x0, mesh)
    size = -(-batch // parts)
    x0 = pad_nan_rows(x0, size * parts)
    pipeline = at_once(pipeline, [jax.default_backend()])
    solutions = map_concurrently(lambda k: solve_cascade(pipeline, x0[k * size : (k + 1) * size], mesh),
                                 range(parts), parts)
    return jax.tree.map(lambda *a: jnp.concatenate(a)[:batch], *solutions)


def solve(x0: ArrayLike, pipeline: LandingPipeline | None = None, *, workers: int | None = None,
          **options) -> LandingSolution:
    """Solve the optimal landing problem from x0 of shape (12,) or (B, 12).

    jit-compiled: the first call for a batch size compiles (minutes on CPU), later calls reuse
    it; batches of up to 256 rows are padded to a power of two (at least 4) first, so that
    nearby sizes share one compiled program (`bucket_size`).

    Differentiable: `jax.grad` / `jax.jvp` of any output with respect to x0, or to the arrays
    of `model` (mass, inertia), use the implicit function theorem at the converged solutions
    (not the Newton iterations); e.g. `jax.grad(lambda x: solve(x).cost.sum())(x0)` equals
    lambda(0) up to the discretisation error. Failed rows have zero gradient.

    **Arguments:**

    - `x0`: the initial states, (12,) or (B, 12). Rows with bad values (NaN/inf, |theta| near
      pi/2) fail alone with a status; a wrong shape raises ValueError.
    - `pipeline`: a ready `LandingPipeline` (default: the shipped one).
    - `workers`: how many sub-batches run at once, each in a host thread (`solve_parts`), which
      keeps every core of a CPU busy through the long tails of the solves. Default: on a CPU one
      per usable core (divided by the local devices), elsewhere 1 (`default_workers`); no
      sub-batch is made smaller than `MIN_PART_ROWS`; 1 runs one program. With several local
      devices each sub-batch is split over them (as `solve_sharded`).
    - `options`: fields of the default `LandingPipeline` to override (e.g. `n_steps`,
      `n_nodes`, `tol`, `tf_predictor`, `model`).

    **Returns:**
    A `LandingSolution` with a leading batch axis (B = 1 for a single state), rows in input
    order, whatever `workers` is.
    """
    if workers is not None and workers < 1:
        raise ValueError(f"workers must be at least 1, not {workers}")
    x0 = _validated_x0(x0)
    batch = x0.shape[0]
    pipeline = _resolve_pipeline(pipeline, options)
    padded = pad_rows(x0, bucket_size(batch))
    if isinstance(x0, jax.core.Tracer):
        # Under a transformation the host-side cascade cannot look at the results. Without its
        # library the full pipeline is the same program whatever library was given.
        solution = run_full(dataclasses.replace(pipeline, library=None), padded)
    else:
        mesh = batch_mesh() if jax.local_device_count() > 1 else None
        workers = default_workers() if workers is None else workers
        solution = solve_parts(pipeline, padded, mesh, workers)
    return jax.tree.map(lambda a: a[:batch], solution)
