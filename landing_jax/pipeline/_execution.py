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

#: Rows per compiled program of the fast path's stages on a CPU: every batch runs through
#: programs of this size (a batch of 1 is padded with rows that fail as bad input and cost
#: little), so a process compiles each stage once (docs/results.md, "Compilation"). 8, not 32:
#: a program of 8 rows has no compaction level (`Execution.compaction` leaves out sizes below
#: 8), so each of its loops is traced once, and front compiled in 27.0 against 59.2 s and
#: loaded in 1.3-1.4 against 6.6 s; a new process on a machine that has solved imports and
#: lands in 3.3-4.3 against 6.7-10.4 s. The price is the loops' tails, paid per program: batch
#: 256 takes 1.12-1.29x the time (`Execution(rows=32)` for long batch jobs). 4 rows: 1.41x,
#: no shorter compile; 16 rows: 0.88x of 32 rows' compile, no faster (docs/history.md, 22).
ROWS = 8
#: Rows per compiled program of the fast path's stages on other backends (a GPU's parallelism
#: is the batch; not measured against other sizes).
ACCELERATOR_ROWS = 32
#: Rows per compiled program of the full pipeline (the fallback): six candidate homotopies
#: per row, and only the rows the fast path fails go there.
FALLBACK_ROWS = 8


class Execution(eqx.Module):
    """How `solve` runs a batch.

    **Fields:**
    - `linear_solver`: the staircase solver of every Newton iteration (`KernelStaircase`:
      the compiled CPU kernels; `LapackStaircase`: jnp/LAPACK, the GPU's).
    - `compaction`: where every batched loop moves its last running rows into smaller batches.
    - `rows`: rows per compiled program of the fast path (`ROWS` on a CPU); `fallback_rows`:
      of the full pipeline.
    - `workers`: programs that run at once, each in a host thread (a CPU's cores stay busy
      through the long tails of the solves).
    - `mesh`: devices over which each program's rows are split (`jax.shard_map`: paths are
      independent, so nothing is communicated); None: one device.
    - `cache`: the folder of compiled programs kept across processes (None: none).
    """

    linear_solver: AbstractStaircase
    # From 8 rows: the fast path's programs of 8 rows (`ROWS`) have no level, the full
    # pipeline's loops over 48 rows (six candidates of 8) move their last running ones into
    # batches of 24 and 12. With 32-row programs the levels bought 0.059-0.065 against
    # 0.069-0.070 s/path at batch 256 (docs/history.md, 17; the half size 0.93x, 20.2); 8-row
    # programs without levels compile front in less than half the time, for 1.12-1.29x the
    # time at batch 256 (22).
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
    they load (else chunked LAPACK calls, which programs running at once need), programs of
    `ROWS` rows and one worker per usable core; elsewhere LAPACK on whole batches, programs of
    `ACCELERATOR_ROWS` rows and one worker; every local device in
    the mesh where there are several; the user's cache folder (`LANDING_JAX_CACHE_DIR`)."""
    cpu = jax.default_backend() == "cpu"
    devices = jax.local_device_count()
    workers = max(1, usable_cores() // devices) if cpu else 1
    linear = default_staircase(concurrent=workers > 1 or devices > 1)
    return Execution(linear_solver=linear, rows=ROWS if cpu else ACCELERATOR_ROWS, workers=workers,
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
