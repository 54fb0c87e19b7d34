"""Per-path outcomes of a solve: an integer code per path, with readable messages.

Errors are data: a batched solve never raises because one path failed; each path carries
one of these codes, and `success` is exactly `status == Status.SUCCESS`.
"""

import enum

import numpy as np


class Status(enum.IntEnum):
    """Outcome of solving one path. The integer values are stable (they are saved in files)."""

    SUCCESS = 0
    MAX_ITERATIONS = 1
    SINGULAR_JACOBIAN = 2
    NONFINITE = 3
    TOLERANCE_NOT_MET = 4
    BOUNDARY_CONDITIONS = 5
    INVALID_INPUT = 6
    SINGULAR_ATTITUDE = 7
    CONTINUATION_FAILED = 8
    NEGATIVE_FINAL_TIME = 9
    VERIFICATION_FAILED = 10
    KNOWN_EXTREMAL = 11

    @property
    def message(self) -> str:
        return _MESSAGES[self]


_MESSAGES = {
    Status.SUCCESS: "converged: Newton, collocation error, boundary conditions all within tolerance",
    Status.MAX_ITERATIONS: "Newton did not converge within the iteration/Jacobian budget",
    Status.SINGULAR_JACOBIAN: "singular Newton matrix (zero pivot)",
    Status.NONFINITE: "non-finite values (NaN/inf) in the residual or the solution",
    Status.TOLERANCE_NOT_MET: "Newton converged but the collocation error estimate is above tolerance",
    Status.BOUNDARY_CONDITIONS: "boundary or transversality conditions violated",
    Status.INVALID_INPUT: "invalid input (non-finite initial state)",
    Status.SINGULAR_ATTITUDE: "initial attitude where the model is singular (|theta| near pi/2)",
    Status.CONTINUATION_FAILED: "the continuation (space marching) did not reach the initial state",
    Status.NEGATIVE_FINAL_TIME: "the free-time solve converged to a non-positive final time",
    Status.VERIFICATION_FAILED: "independent verification (re-integration) failed",
    Status.KNOWN_EXTREMAL: "the cheapest-extremal check's march reached the extremal the row has already "
                           "(not solved again on the final mesh)",
}


def status_messages(status) -> np.ndarray:
    """Return the readable reason for each code in `status` (any shape) as a string array."""
    codes = np.asarray(status)
    return np.vectorize(lambda c: f"{Status(int(c)).name}: {Status(int(c)).message}", otypes=[str])(
        codes
    )
