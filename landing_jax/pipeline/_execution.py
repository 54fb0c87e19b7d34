"""How a batch runs on this machine: one `Execution` object, resolved once from the machine.

Nothing here changes an answer (the tests check that splits, threads, devices and the two
linear solvers agree to rounding); it changes speed, memory and compile time only. As lineax
passes a solver object, `solve(x0, execution=...)` takes one; the default needs no choice
(`default_execution()`), and every benchmark prints the one it ran with (`describe`).
"""

import dataclasses
import functools
from pathlib import Path

import equinox as eqx
import jax
from jax.sharding import Mesh

from .._compaction import Compaction
from .._devices import usable_cores
from ..bvp import AbstractStaircase, KernelStaircase, LapackStaircase, default_staircase
from ._programs import cache_dir

#: Rows per compiled program of the fast path's stages: every batch runs through programs of
#: this size (a batch of 1 is padded with rows that fail as bad input and cost little), so a
#: process compiles each stage once (docs/results.md, "Compilation").
ROWS = 32
#: Rows per compiled program of the full pipeline (the fallback): six candidate homotopies
#: per row, and only the rows the fast path fails go there.
FALLBACK_ROWS = 8


class Execution(eqx.Module):
    """How `solve` runs a batch.

    **Fields:**
    - `linear_solver`: the staircase solver of every Newton iteration (`KernelStaircase`:
      the compiled CPU kernels; `LapackStaircase`: jnp/LAPACK, the GPU's).
    - `compaction`: where every batched loop moves its last running rows into smaller batches.
    - `rows`: rows per compiled program of the fast path; `fallback_rows`: of the full pipeline.
    - `workers`: programs that run at once, each in a host thread (a CPU's cores stay busy
      through the long tails of the solves).
    - `mesh`: devices over which each program's rows are split (`jax.shard_map`: paths are
      independent, so nothing is communicated); None: one device.
    - `cache`: the folder of compiled programs kept across processes (None: none).
    """

    linear_solver: AbstractStaircase
    # From 8 rows (a loop over 32 rows moves its last 8 running ones into a batch of 8; the
    # full pipeline's 48 into 12): against none (the minimum of 32 left no size below the
    # program's) 0.059-0.065 against 0.069-0.070 s/path at batch 256 and single states in a
    # median 0.34 against 0.57 s; sizes down to 2 were about as fast and compiled longer
    # (docs/history.md, 17). The half-size level (16 of 32 rows) is for the check's extra
    # solves: about a third of them fail and run the whole trial budget, so a sub-batch
    # rarely falls to 8 running rows before its end; 0.93x the time at batch 256 (mean of 3
    # alternations), 10% more compile time (docs/history.md, 20.2).
    compaction: Compaction = Compaction((0.5, 0.25, 0.0625), 8)
    rows: int = eqx.field(static=True, default=ROWS)
    fallback_rows: int = eqx.field(static=True, default=FALLBACK_ROWS)
    workers: int = eqx.field(static=True, default=1)
    mesh: Mesh | None = eqx.field(static=True, default=None)
    cache: Path | None = eqx.field(static=True, default=None)

    def __check_init__(self):
        for name in ("rows", "fallback_rows", "workers"):
            if getattr(self, name) < 1:
                raise ValueError(f"Execution.{name} must be at least 1, not {getattr(self, name)}")
        if self.mesh is not None and self.mesh.axis_names != ("batch",):
            raise ValueError(f"Execution.mesh must have one axis named 'batch', not {self.mesh.axis_names}")

    @property
    def devices(self) -> int:
        return 1 if self.mesh is None else self.mesh.size

    def describe(self) -> dict:
        """A JSON-able record of this execution (what every benchmark prints)."""
        return {"linear_solver": repr(self.linear_solver), "compaction": list(self.compaction.fractions),
                "compaction_min_rows": self.compaction.min_rows, "rows": self.rows,
                "fallback_rows": self.fallback_rows, "workers": self.workers, "devices": self.devices,
                "backend": jax.default_backend(), "cache": None if self.cache is None else str(self.cache)}


def batch_mesh(devices=None) -> Mesh:
    """Return a one-axis mesh named "batch" over `devices` (default: all of `jax.devices()`)."""
    import numpy as np

    devices = jax.devices() if devices is None else list(devices)
    return Mesh(np.array(devices), ("batch",))


@functools.cache
def default_execution() -> Execution:
    """Return this machine's execution, resolved once: on a CPU the compiled kernels where
    they load (else chunked LAPACK calls, which programs running at once need) and one worker
    per usable core; elsewhere LAPACK on whole batches and one worker; every local device in
    the mesh where there are several; the user's cache folder (`LANDING_JAX_CACHE_DIR`)."""
    cpu = jax.default_backend() == "cpu"
    devices = jax.local_device_count()
    workers = max(1, usable_cores() // devices) if cpu else 1
    linear = default_staircase(concurrent=workers > 1 or devices > 1)
    return Execution(linear_solver=linear, workers=workers,
                     mesh=batch_mesh() if devices > 1 else None, cache=cache_dir())


def for_concurrency(execution: Execution) -> Execution:
    """`execution` made safe for several programs at once on a CPU: LAPACK calls chunked
    (whole-batch calls running at once deadlock XLA's CPU backend, `landing_jax.bvp._lapack`)."""
    linear = execution.linear_solver
    concurrent = execution.workers > 1 or execution.devices > 1
    if concurrent and jax.default_backend() == "cpu" and isinstance(linear, LapackStaircase) and not linear.chunked:
        return dataclasses.replace(execution, linear_solver=dataclasses.replace(linear, chunked=True))
    return execution


__all__ = ["Execution", "KernelStaircase", "LapackStaircase", "batch_mesh", "default_execution"]
