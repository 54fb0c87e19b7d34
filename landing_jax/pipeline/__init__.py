"""The paper's method end to end: `solve(x0)` for one state or a batch."""

import dataclasses
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import ArrayLike

from ._cascade import solve_cascade
from ._pipeline import LandingPipeline, default_pipeline
from ._solution import LandingSolution

_DEFAULT: dict = {}


@eqx.filter_jit
def _run(pipeline: LandingPipeline, x0):
    return pipeline(x0)


def _warn_if_float32_fallback(x0) -> None:
    """Warn when x0 is float64 NumPy data or Python numbers that JAX, with x64 disabled, would
    silently turn into float32 (and so solve in float32)."""
    if jax.config.jax_enable_x64 or isinstance(x0, jax.Array):
        return
    if isinstance(x0, (np.ndarray, np.generic)):
        lossy = x0.dtype == np.float64
    else:  # Python data (numbers, lists): double precision, cast to float64 under x64
        try:
            lossy = np.asarray(x0).dtype.kind in "fiu"
        except Exception:  # noqa: BLE001 - jnp.asarray below raises the proper error
            return
    if lossy:
        warnings.warn(
            "x0 is float64 data but JAX's x64 mode is disabled, so landing_jax solves it in float32. "
            "float64 is the library's default precision: enable it with "
            'jax.config.update("jax_enable_x64", True) at the start of the program (or pass float32 '
            "x0 to solve in single precision deliberately).",
            UserWarning,
            stacklevel=4,
        )


def _validated_x0(x0: ArrayLike):
    """Return x0 as a floating (B, 12) array; raise ValueError for any other shape."""
    _warn_if_float32_fallback(x0)
    x0 = jnp.asarray(x0)
    if not jnp.issubdtype(x0.dtype, jnp.floating):
        x0 = x0.astype(float)
    if x0.ndim == 1:
        x0 = x0[None]
    if x0.ndim != 2 or x0.shape[-1] != 12 or x0.shape[0] == 0:
        raise ValueError(f"x0 must have shape (12,) or (B, 12) with B >= 1, got {np.shape(x0)}")
    return x0


#: `solve` pads a batch of B <= MAX_BUCKET rows up to the next power of two (at least
#: MIN_BUCKET), so that batches of 1, 2, 3 or 4 states share one compiled program (compiling
#: takes minutes on a CPU; solving 4 states instead of 1 takes seconds). Larger batches run
#: at their own size.
MIN_BUCKET, MAX_BUCKET = 4, 256


def bucket_size(batch: int) -> int:
    """Return the batch size `solve` compiles for a batch of `batch` rows."""
    if batch > MAX_BUCKET:
        return batch
    return max(MIN_BUCKET, 1 << (batch - 1).bit_length())


def pad_rows(tree, size: int):
    """Return `tree` with every leaf's leading axis padded to `size` with copies of its last row."""
    def pad(a):
        a = jnp.asarray(a)
        extra = size - a.shape[0]
        return a if extra == 0 else jnp.concatenate([a, jnp.repeat(a[-1:], extra, axis=0)])

    return jax.tree.map(pad, tree)


def _resolve_pipeline(pipeline: LandingPipeline | None, options: dict) -> LandingPipeline:
    """Return `pipeline`, or the default one with `options`, cached per options."""
    if pipeline is not None:
        if options:
            raise ValueError("pass either a pipeline or options, not both")
        return pipeline
    hashable = not any(isinstance(v, eqx.Module) for v in options.values())
    key = tuple(sorted(options.items())) if hashable else None
    if key is not None and key in _DEFAULT:
        return _DEFAULT[key]
    pipeline = default_pipeline(**options)
    if key is not None:
        _DEFAULT[key] = pipeline
    return pipeline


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
        solution = _run(dataclasses.replace(pipeline, library=None), padded)
    else:
        mesh = batch_mesh() if jax.local_device_count() > 1 else None
        solution = solve_cascade(pipeline, padded, mesh)
    return jax.tree.map(lambda a: a[:batch], solution)


from ._sharding import batch_mesh, solve_sharded  # noqa: E402
from ._verified import VerifiedLanding, refine_unverified, solve_chunked, solve_verified  # noqa: E402

__all__ = ["LandingPipeline", "LandingSolution", "VerifiedLanding", "batch_mesh", "bucket_size",
           "default_pipeline", "refine_unverified", "solve", "solve_chunked", "solve_sharded",
           "solve_verified"]
