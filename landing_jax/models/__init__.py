"""Concrete optimal control problems."""

from .lq_landing import LQLanding
from .quadrotor import (
    INITIAL_SET_BOUNDS,
    STATE_NAMES,
    Quadrotor,
    in_initial_set,
    sample_initial_states,
)

__all__ = [
    "INITIAL_SET_BOUNDS",
    "LQLanding",
    "Quadrotor",
    "STATE_NAMES",
    "in_initial_set",
    "sample_initial_states",
]
