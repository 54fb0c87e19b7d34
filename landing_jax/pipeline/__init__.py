"""The paper's method end to end: `solve(x0)` for one state or a batch.

This package only re-exports: `solve` is in `_solve`, the batch padding (`bucket_size`,
`pad_rows`) in `landing_jax._batching`. The private names below stay importable from here
because experiments and tests use them (`landing_jax.pipeline.pad_rows`, `._resolve_pipeline`).
"""

from .._batching import MAX_BUCKET, MIN_BUCKET, _validated_x0, bucket_size, pad_rows  # noqa: F401
from ._pipeline import _DEFAULT, LandingPipeline, _resolve_pipeline, default_pipeline  # noqa: F401
from ._sharding import batch_mesh, solve_sharded
from ._solution import LandingSolution
from ._solve import solve
from ._verified import VerifiedLanding, refine_unverified, solve_chunked, solve_verified

__all__ = ["LandingPipeline", "LandingSolution", "VerifiedLanding", "batch_mesh", "bucket_size",
           "default_pipeline", "refine_unverified", "solve", "solve_chunked", "solve_sharded",
           "solve_verified"]
