"""landing_jax: optimal landing by the indirect method, batched, jit-compiled and differentiable."""

# float64 is the library's default precision (the Pontryagin system is stiff in both time
# directions), but importing it changes no JAX setting: enable float64 in your script or notebook
# with `jax.config.update("jax_enable_x64", True)`. float32 arrays run in single precision.

from . import bvp, continuation, data, models, ocp, pipeline, tf_predictor, validation
from ._devices import use_host_devices
from ._status import Status, status_messages
from .pipeline import (
    Execution,
    ExtremalCheck,
    Homotopy,
    LandingProblem,
    LandingSolution,
    VerifiedLanding,
    WarmStart,
    solve,
    solve_sharded,
    solve_verified,
)
from .validation import Verification, verify

__all__ = [
    "Execution",
    "ExtremalCheck",
    "Homotopy",
    "LandingProblem",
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
    "use_host_devices",
    "validation",
    "Verification",
    "VerifiedLanding",
    "WarmStart",
    "verify",
]
