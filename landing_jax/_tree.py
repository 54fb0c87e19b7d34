"""Per-path selection over batched pytrees."""

import jax
import jax.numpy as jnp


def where_batch(mask, a, b):
    """Return a where `mask` (B,) is True, else b, for pytrees whose leaves have a leading B axis."""

    def pick(x, y):
        return jnp.where(mask.reshape(mask.shape + (1,) * (x.ndim - 1)), x, y)

    return jax.tree_util.tree_map(pick, a, b)
