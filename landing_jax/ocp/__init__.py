"""Optimal control problems and the Pontryagin boundary value problems derived from them."""

from ._bvp import FreeTimeCondition, LandingArgs, PontryaginBVP
from ._cost import cost_to_go, interval_integrals, path_cost
from ._pmp import PontryaginSystem
from ._problem import AbstractOptimalControlProblem

__all__ = [
    "AbstractOptimalControlProblem",
    "FreeTimeCondition",
    "LandingArgs",
    "cost_to_go",
    "interval_integrals",
    "path_cost",
    "PontryaginBVP",
    "PontryaginSystem",
]
