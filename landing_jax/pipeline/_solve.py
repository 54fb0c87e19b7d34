"""`solve`: the paper's method end to end, for one state or a batch."""

import dataclasses

import jax
from jaxtyping import ArrayLike

from .._batching import _validated_x0, bucket_size, pad_rows
from ._cascade import run_full, solve_cascade
from ._pipeline import LandingPipeline, _resolve_pipeline
from ._sharding import batch_mesh
from ._solution import LandingSolution


def solve(x0: ArrayLike, pipeline: LandingPipeline | None = None, **options) -> LandingSolution:
    """Solve the optimal landing problem from x0 of shape (12,) or (B, 12).

    Returns a `LandingSolution` with a leading batch axis (B = 1 for a single state). Rows with
    bad values (NaN/inf, |theta| near pi/2) fail alone with a status; a wrong shape raises
    ValueError. `options` override fields of the default `LandingPipeline` (e.g. `n_steps`,
    `n_nodes`, `tol`, `tf_predictor`, `model`); or pass a ready `pipeline`. jit-compiled: the
    first call for a batch size compiles (minutes on CPU), later calls reuse it; batches of up
    to 256 rows are padded to a power of two (at least 4) first, so that nearby sizes share
    one compiled program (`bucket_size`).

    Differentiable: `jax.grad` / `jax.jvp` of any output with respect to x0, or to the arrays
    of `model` (mass, inertia), use the implicit function theorem at the converged solutions
    (not the Newton iterations); e.g. `jax.grad(lambda x: solve(x).cost.sum())(x0)` equals
    lambda(0) up to the discretisation error. Failed rows have zero gradient.
    """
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
        solution = solve_cascade(pipeline, padded, mesh)
    return jax.tree.map(lambda a: a[:batch], solution)
