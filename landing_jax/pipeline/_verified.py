"""Solutions checked independently, with the mesh refined where a path needs it.

`solve` returns paths that passed the solver's own strict check. `solve_verified` adds the
independent diffrax check (`landing_jax.verify`) and re-solves, on a twice finer mesh, every
success that fails it; a path that fails again is returned as a failure
(`Status.VERIFICATION_FAILED`, NaN trajectories), never as a solution. This is host-side
orchestration over chunks of one compiled batch size, so it also serves batches larger than
memory holds as one program; its arrays are NumPy arrays.
"""

import dataclasses

import equinox as eqx
import numpy as np
from jaxtyping import ArrayLike, Bool

from .. import validation as _validation
from .._batching import _validated_x0, pad_rows
from .._status import Status
from . import _solve
from ._pipeline import LandingPipeline, _resolve_pipeline
from ._solution import LandingSolution

#: Rows per compiled chunk: the full pipeline's memory grows linearly with the rows of a batch
#: (candidates times rows), and this size keeps it, with the process and its compilation,
#: within 8 GB (docs/results.md, "Memory"; experiments/memory_scaling.py).
DEFAULT_BATCH_SIZE = 64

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


def solve_chunked(x0: ArrayLike, pipeline: LandingPipeline | None = None, *,
                  batch_size: int = DEFAULT_BATCH_SIZE, progress: bool = False, solve_fn=None,
                  **options) -> LandingSolution:
    """Return the `LandingSolution` of x0 (B, 12) as NumPy arrays, solved `batch_size` rows at
    a time (the last chunk is padded, so that every chunk reuses one compiled program).
    `pipeline` / `options` are those of `landing_jax.solve`; `progress` shows a progress bar.
    `solve_fn(chunk, pipeline)` solves each chunk (default `landing_jax.solve`)."""
    from tqdm.auto import tqdm

    # The defaults are looked up on the modules at call time (the one seam the CLI tests use).
    solve_fn = _solve.solve if solve_fn is None else solve_fn
    x0 = np.asarray(_validated_x0(x0))
    pipeline = _resolve_pipeline(pipeline, options)
    parts = []
    for start in tqdm(range(0, x0.shape[0], batch_size), desc="solving", unit="batch",
                      disable=not progress):
        chunk = x0[start : start + batch_size]
        n = chunk.shape[0]
        if x0.shape[0] > batch_size:
            chunk = pad_rows(chunk, batch_size)
        parts.append({k: v[:n] for k, v in _fields(solve_fn(chunk, pipeline)).items()})
    return _rebuild(LandingSolution, {k: np.concatenate([p[k] for p in parts]) for k in parts[0]})


def refine_unverified(solution: LandingSolution, verification, pipeline: LandingPipeline | None = None,
                      *, batch_size: int = DEFAULT_BATCH_SIZE, progress: bool = False, solve_fn=None,
                      verify_fn=None, **options) -> VerifiedLanding:
    """Re-solve on a mesh of 2N - 1 nodes (N = the pipeline's `n_nodes`) every success of
    `solution` that failed `verification`, verify the new solutions, and return the merged
    `VerifiedLanding`: rows that pass take the new solution, rows that fail again become
    failures with status VERIFICATION_FAILED. `pipeline` / `options`: those `solution` came from.
    `solve_fn` / `verify_fn` replace `landing_jax.solve` / `landing_jax.verify`."""
    verify_fn = _validation.verify if verify_fn is None else verify_fn
    pipeline = _resolve_pipeline(pipeline, options)
    sol, check = _fields(solution), _fields(verification)
    redo = np.flatnonzero(sol["success"] & ~check["passed"])
    refined = np.zeros(sol["success"].shape, bool)
    refined[redo] = True
    if redo.size:
        fine_pipeline = dataclasses.replace(pipeline, n_nodes=2 * pipeline.n_nodes - 1)
        fine = solve_chunked(sol["x0"][redo], fine_pipeline, batch_size=batch_size, progress=progress,
                             solve_fn=solve_fn)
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
    return VerifiedLanding(_rebuild(LandingSolution, sol), _rebuild(type(verification), check),
                           refined)


def solve_verified(x0: ArrayLike, pipeline: LandingPipeline | None = None, *,
                   batch_size: int = DEFAULT_BATCH_SIZE, progress: bool = False, solve_fn=None,
                   verify_fn=None, **options) -> VerifiedLanding:
    """Solve x0 of shape (12,) or (B, 12), verify every success independently, and re-solve on
    a twice finer mesh the successes that fail (`refine_unverified`). Returns a
    `VerifiedLanding` whose successes all passed `landing_jax.verify`. `solve_fn` /
    `verify_fn` replace `landing_jax.solve` / `landing_jax.verify`."""
    verify_fn = _validation.verify if verify_fn is None else verify_fn
    pipeline = _resolve_pipeline(pipeline, options)
    solution = solve_chunked(x0, pipeline, batch_size=batch_size, progress=progress, solve_fn=solve_fn)
    verification = verify_fn(solution)
    return refine_unverified(solution, verification, pipeline, batch_size=batch_size,
                             progress=progress, solve_fn=solve_fn, verify_fn=verify_fn)
