"""The paper's method end to end: `solve(x0)` for one state or a batch."""

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import ArrayLike

from ._pipeline import LandingPipeline, default_pipeline
from ._solution import LandingSolution

_DEFAULT: dict = {}


@eqx.filter_jit
def _run(pipeline: LandingPipeline, x0):
    return pipeline(x0)


def _validated_x0(x0: ArrayLike):
    """Return x0 as a floating (B, 12) array; raise ValueError for any other shape."""
    x0 = jnp.asarray(x0)
    if not jnp.issubdtype(x0.dtype, jnp.floating):
        x0 = x0.astype(float)
    if x0.ndim == 1:
        x0 = x0[None]
    if x0.ndim != 2 or x0.shape[-1] != 12 or x0.shape[0] == 0:
        raise ValueError(f"x0 must have shape (12,) or (B, 12) with B >= 1, got {np.shape(x0)}")
    return x0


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
    first call for a batch size compiles (minutes on CPU), later calls reuse it.

    Differentiable: `jax.grad` / `jax.jvp` of any output with respect to x0, or to the arrays
    of `model` (mass, inertia), use the implicit function theorem at the converged solutions
    (not the Newton iterations); e.g. `jax.grad(lambda x: solve(x).cost.sum())(x0)` equals
    lambda(0) up to the discretisation error. Failed rows have zero gradient.
    """
    return _run(_resolve_pipeline(pipeline, options), _validated_x0(x0))


from ._sharding import batch_mesh, solve_sharded  # noqa: E402

__all__ = ["LandingPipeline", "LandingSolution", "batch_mesh", "default_pipeline", "solve",
           "solve_sharded"]
