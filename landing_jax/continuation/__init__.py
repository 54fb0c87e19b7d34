"""Continuation and warm starts: the paper's space marching (Alg. 3) as a `lax.scan` homotopy."""

from ._adaptive import AdaptiveMarch, adaptive_march
from ._algorithms import algorithm_1, algorithm_2, algorithm_3
from ._marching import MarchProblem, MarchResult, geometric_schedule, space_march, straight_guess, uniform_schedule
from ._warm import WarmMarch, warm_march

__all__ = ["AdaptiveMarch", "adaptive_march", "MarchProblem", "MarchResult", "geometric_schedule", "space_march",
           "straight_guess", "uniform_schedule", "algorithm_1", "algorithm_2", "algorithm_3",
           "WarmMarch", "warm_march"]
