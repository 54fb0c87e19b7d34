"""A batched, jit-compiled collocation solver for two-point boundary value problems."""

from .._compaction import Compaction
from ._collocation import JacobianBlocks, Residual, jacobian, residual
from ._implicit import implicit_solution
from ._linear import AbstractStaircase, KernelStaircase, LapackStaircase, default_staircase
from ._mesh import equidistribute, hermite_evaluate, rms_residuals
from ._newton import ChordNewton, NewtonProblem, NewtonState
from ._problem import AbstractTwoPointBVP
from ._solution import BVPSolution
from ._solver import CollocationSolver, RoundState
from ._staircase import StaircaseLU
from ._staircase import factor as staircase_factor
from ._staircase import solve as staircase_solve

__all__ = [
    "AbstractStaircase",
    "AbstractTwoPointBVP",
    "BVPSolution",
    "ChordNewton",
    "CollocationSolver",
    "Compaction",
    "JacobianBlocks",
    "KernelStaircase",
    "LapackStaircase",
    "NewtonProblem",
    "NewtonState",
    "Residual",
    "RoundState",
    "StaircaseLU",
    "default_staircase",
    "equidistribute",
    "hermite_evaluate",
    "implicit_solution",
    "jacobian",
    "residual",
    "rms_residuals",
    "staircase_factor",
    "staircase_solve",
]
