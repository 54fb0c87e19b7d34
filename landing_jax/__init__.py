"""landing_jax: optimal landing by the indirect method, batched, jit-compiled and differentiable."""

import jax

# float64 by default (the Pontryagin system is stiff in both time directions); pass float32
# arrays to run in single precision.
jax.config.update("jax_enable_x64", True)

from . import bvp, models, ocp  # noqa: E402
from ._status import Status, status_messages  # noqa: E402

__all__ = ["Status", "bvp", "models", "ocp", "status_messages"]
