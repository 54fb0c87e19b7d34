"""Continuation and warm starts: the paper's space marching (Alg. 3) as a `lax.scan` homotopy."""

from ._marching import MarchResult, geometric_schedule, space_march, straight_guess, uniform_schedule

__all__ = ["MarchResult", "geometric_schedule", "space_march", "straight_guess", "uniform_schedule"]
