"""Checking and padding batches of initial states, shared by `pipeline` and `validation`
(below both, so that neither imports the other for it)."""

import warnings

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import ArrayLike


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


def pad_nan_rows(x0, size: int):
    """Return the states x0 (R, n), R <= size, padded to `size` rows with NaN rows: the pipeline
    reports those as bad input and never marches them, so a padded sub-batch costs little more
    than its real rows."""
    x0 = jnp.asarray(x0)
    return jnp.concatenate([x0, jnp.full((size - x0.shape[0], x0.shape[1]), jnp.nan, x0.dtype)])
