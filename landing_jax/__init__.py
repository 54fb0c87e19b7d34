"""landing_jax: optimal landing by the indirect method, batched, jit-compiled and differentiable."""

import jax

# float64 by default (the Pontryagin system is stiff in both time directions); pass float32
# arrays to run in single precision.
jax.config.update("jax_enable_x64", True)

from . import bvp, continuation, data, models, ocp, pipeline, tf_predictor, validation  # noqa: E402
from ._status import Status, status_messages  # noqa: E402
from .pipeline import (  # noqa: E402
    LandingPipeline,
    LandingSolution,
    VerifiedLanding,
    solve,
    solve_sharded,
    solve_verified,
)
from .validation import Verification, verify  # noqa: E402

__all__ = [
    "LandingPipeline",
    "LandingSolution",
    "Status",
    "bvp",
    "continuation",
    "data",
    "models",
    "ocp",
    "pipeline",
    "solve",
    "solve_sharded",
    "solve_verified",
    "status_messages",
    "tf_predictor",
    "validation",
    "Verification",
    "VerifiedLanding",
    "verify",
]
