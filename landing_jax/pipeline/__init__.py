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


def solve(x0: ArrayLike, pipeline: LandingPipeline | None = None, **options) -> LandingSolution:
    """Solve the optimal landing problem from x0 of shape (12,) or (B, 12).

    Returns a `LandingSolution` with a leading batch axis (B = 1 for a single state). Rows with
    bad values (NaN/inf, |theta| near pi/2) fail alone with a status; a wrong shape raises
    ValueError. `options` override fields of the default `LandingPipeline` (e.g. `n_steps`,
    `n_nodes`, `tol`, `tf_predictor`); or pass a ready `pipeline`. jit-compiled: the first call
    for a batch size compiles (about a minute or two on CPU), later calls reuse it.
    """
    x0 = jnp.asarray(x0)
    if not jnp.issubdtype(x0.dtype, jnp.floating):
        x0 = x0.astype(float)
    if x0.ndim == 1:
        x0 = x0[None]
    if x0.ndim != 2 or x0.shape[-1] != 12 or x0.shape[0] == 0:
        raise ValueError(f"x0 must have shape (12,) or (B, 12) with B >= 1, got {np.shape(x0)}")
    if pipeline is None:
        hashable = not isinstance(options.get("tf_predictor"), eqx.Module)
        key = tuple(sorted(options.items())) if hashable else None
        if key is None or key not in _DEFAULT:
            pipeline = default_pipeline(**options)
            if key is not None:
                _DEFAULT[key] = pipeline
        else:
            pipeline = _DEFAULT[key]
    elif options:
        raise ValueError("pass either a pipeline or options, not both")
    return _run(pipeline, x0)


__all__ = ["LandingPipeline", "LandingSolution", "default_pipeline", "solve"]
