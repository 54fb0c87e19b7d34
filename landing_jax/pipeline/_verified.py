"""Solutions checked independently, with the mesh refined where a path needs it.

`solve` returns paths that passed the solver's own strict check. `solve_verified` adds the
independent diffrax check (`landing_jax.verify`) and re-solves, on a twice finer mesh, every
success that fails it; a path that fails again is returned as a failure
(`Status.VERIFICATION_FAILED`, NaN trajectories), never as a solution. It works in blocks of
rows (a progress bar per block, and the memory of one block's solutions on the device); its
arrays are NumPy arrays.
"""

import dataclasses

import equinox as eqx
import numpy as np
from jaxtyping import ArrayLike, Bool

from .. import validation as _validation
from .._batching import _validated_x0
from .._status import Status
from . import _solve
from ._config import LandingProblem, WarmStart
from ._execution import Execution
from ._solution import LandingSolution

#: Rows per block of `solve_chunked`: a progress step, and the memory of one block's returned
#: trajectories (about 27 kB per row at 100 samples); it changes no answer and no program.
BLOCK = 256

#: LandingSolution fields that hold NaN on a failed row.
PATH_FIELDS = ("tf", "cost", "t", "x", "lam", "u", "thrust", "cost_to_go")


class VerifiedLanding(eqx.Module):
    """The result of `solve_verified` for B initial states (NumPy arrays, rows in input order).

    - `solution`: a `LandingSolution`; every row with `success` True passed `verify`.
    - `verification`: the `landing_jax.Verification` of each row's last solve.
    - `refined` (B,): rows that failed verification on the first mesh and were re-solved on the
      finer one (successes among them passed on the finer mesh; the rest are failures).
    """

    solution: LandingSolution
    verification: eqx.Module
    refined: Bool[np.ndarray, " B"]


def _fields(module) -> dict[str, np.ndarray]:
    """Return NumPy copies of the fields of `module` that are set (not None)."""
    return {f.name: np.array(getattr(module, f.name)) for f in dataclasses.fields(module)
            if getattr(module, f.name) is not None}


def _rebuild(cls, module_or_fields):
    """Return `cls` built from NumPy copies of the fields (of a module, or a dict of them)."""
    fields = module_or_fields if isinstance(module_or_fields, dict) else _fields(module_or_fields)
    return cls(**{f.name: fields[f.name] for f in dataclasses.fields(cls) if f.name in fields})


def solve_chunked(x0: ArrayLike, problem: LandingProblem | None = None, warm_start: WarmStart | None = None,
                  execution: Execution | None = None, *, progress: bool = False, solve_fn=None,
                  **kwargs) -> LandingSolution:
    """Return `solve`'s `LandingSolution` of x0 (B, 12) as NumPy arrays, solved `BLOCK` rows at
    a time with a progress bar where `progress`. `solve_fn(x0, problem, warm_start, execution,
    **kwargs)` solves each block (default `landing_jax.solve`)."""
    from tqdm.auto import tqdm

    # The default is looked up on the module at call time (the one seam the CLI tests use).
    solve_fn = _solve.solve if solve_fn is None else solve_fn
    x0 = np.asarray(_validated_x0(x0))
    parts = []
    for start in tqdm(range(0, x0.shape[0], BLOCK), desc="solving", unit="block", disable=not progress):
        block = x0[start : start + BLOCK]
        parts.append(_fields(solve_fn(block, problem, warm_start, execution, **kwargs)))
    return _rebuild(LandingSolution, {k: np.concatenate([p[k] for p in parts]) for k in parts[0]})


def refine_unverified(solution: LandingSolution, verification, problem: LandingProblem | None = None,
                      warm_start: WarmStart | None = None, execution: Execution | None = None, *,
                      progress: bool = False, solve_fn=None, verify_fn=None, **kwargs) -> VerifiedLanding:
    """Re-solve on a mesh of 2N - 1 nodes (N = the problem's `n_nodes`) every success of
    `solution` that failed `verification`, verify the new solutions, and return the merged
    `VerifiedLanding`: rows that pass take the new solution, rows that fail again become
    failures with status VERIFICATION_FAILED. `problem`, `warm_start`, `execution`: those
    `solution` came from. `solve_fn` / `verify_fn` replace `landing_jax.solve` / `verify`."""
    verify_fn = _validation.verify if verify_fn is None else verify_fn
    problem = _solve.default_problem() if problem is None else problem
    sol, check = _fields(solution), _fields(verification)
    redo = np.flatnonzero(sol["success"] & ~check["passed"])
    refined = np.zeros(sol["success"].shape, bool)
    refined[redo] = True
    if redo.size:
        fine_problem = dataclasses.replace(problem, n_nodes=2 * problem.n_nodes - 1)
        fine = solve_chunked(sol["x0"][redo], fine_problem, warm_start, execution, progress=progress,
                             solve_fn=solve_fn, **kwargs)
        fine_check = verify_fn(fine)
        fine, fine_check = _fields(fine), _fields(fine_check)
        ok = fine["success"] & fine_check["passed"]
        for key in sol:
            sol[key][redo[ok]] = fine[key][ok]
        for key in check:
            check[key][redo[ok]] = fine_check[key][ok]
        bad = redo[~ok]
        sol["success"][bad] = False
        check["passed"][bad] = False
        sol["status"][bad] = Status.VERIFICATION_FAILED
        sol["candidate"][bad] = -1
        for key in PATH_FIELDS:
            sol[key][bad] = np.nan
    return VerifiedLanding(_rebuild(LandingSolution, sol), _rebuild(type(verification), check), refined)


def solve_verified(x0: ArrayLike, problem: LandingProblem | None = None, warm_start: WarmStart | None = None,
                   execution: Execution | None = None, *, progress: bool = False, solve_fn=None,
                   verify_fn=None, **kwargs) -> VerifiedLanding:
    """Solve x0 of shape (12,) or (B, 12), verify every success independently, and re-solve on
    a twice finer mesh the successes that fail (`refine_unverified`). Returns a
    `VerifiedLanding` whose successes all passed `landing_jax.verify`. `solve_fn` /
    `verify_fn` replace `landing_jax.solve` / `landing_jax.verify`; `kwargs` go to `solve`."""
    verify_fn = _validation.verify if verify_fn is None else verify_fn
    solution = solve_chunked(x0, problem, warm_start, execution, progress=progress, solve_fn=solve_fn, **kwargs)
    verification = verify_fn(solution)
    return refine_unverified(solution, verification, problem, warm_start, execution, progress=progress,
                             solve_fn=solve_fn, verify_fn=verify_fn, **kwargs)
