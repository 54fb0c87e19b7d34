"""What runs in a worker process: its one-time set-up (cores, JAX settings) and the task call.

A worker lives as long as the cluster, so it compiles each program once; the persistent
compilation cache lets the other workers (and later clusters) load what one compiled. The set-up
is done by the first task a worker process runs, before anything there starts JAX's backends:
XLA sizes its CPU thread pool from the process's CPU affinity when the backend starts
(jax#1539), so a worker pinned before that uses its own cores and no others.
"""

from __future__ import annotations

import dataclasses
import os
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

from .._devices import _backends_started


@dataclasses.dataclass(frozen=True)
class WorkerSetup:
    """How a worker process is set up before its first task.

    - `x64`: `jax_enable_x64` in the worker (the driver's setting: the worker solves in the
      precision the driver would).
    - `cache_dir`: the persistent compilation cache (`jax_compilation_cache_dir`) shared by the
      workers, or None to leave the workers' own setting.
    - `programs_dir`: landing_jax's folder of compiled programs (`LANDING_JAX_CACHE_DIR`, the
      driver's `landing_jax.pipeline.cache_dir()`; "" for none), set in the worker before its
      first solve, so that the workers load what one of them (or the driver) compiled; None
      leaves the workers' own.
    - `cores`: for a cluster started here, the cores of each worker, indexed by the worker's
      name (0 to N - 1); None leaves each worker the affinity it was started with.
    """

    x64: bool
    cache_dir: str | None = None
    cores: tuple[tuple[int, ...], ...] | None = None
    programs_dir: str | None = None


def core_shares(cores: list[int], n_workers: int) -> tuple[tuple[int, ...], ...]:
    """Split `cores` into `n_workers` disjoint, contiguous shares of (nearly) equal size; with
    more workers than cores, the workers take the cores in turn (worker k gets core k mod C)."""
    cores = sorted(cores)
    if n_workers <= len(cores):
        bounds = [k * len(cores) // n_workers for k in range(n_workers + 1)]
        return tuple(tuple(cores[bounds[k] : bounds[k + 1]]) for k in range(n_workers))
    return tuple((cores[k % len(cores)],) for k in range(n_workers))


def _pin(cores: tuple[int, ...]) -> None:
    """Pin every thread of this process to `cores` (threads started later inherit it)."""
    for tid in os.listdir("/proc/self/task"):
        try:
            os.sched_setaffinity(int(tid), cores)
        except (ProcessLookupError, PermissionError):  # a thread that just ended
            pass


_applied: WorkerSetup | None = None


def prepare(setup: WorkerSetup) -> None:
    """Apply `setup` in this worker process (once; a later, different setup updates the JAX
    settings, but the cores stay as first pinned)."""
    global _applied
    if _applied == setup:
        return
    import jax

    if setup.cores is not None and _applied is None:
        from distributed import get_worker

        name = get_worker().name
        try:
            share = setup.cores[int(name) % len(setup.cores)]
        except (TypeError, ValueError):
            share = None  # not a worker of a cluster started by landing_jax
        if share is not None:
            if _backends_started():
                warnings.warn("JAX's backends started in this worker before it was pinned: its XLA "
                              "thread pool keeps the size it had", RuntimeWarning, stacklevel=2)
            _pin(share)
    jax.config.update("jax_enable_x64", setup.x64)
    if setup.programs_dir is not None and _applied is None:
        # Before the first solve: `default_execution()` reads it once per process.
        os.environ["LANDING_JAX_CACHE_DIR"] = setup.programs_dir
    if setup.cache_dir is not None:
        try:
            Path(setup.cache_dir).mkdir(parents=True, exist_ok=True)
            jax.config.update("jax_compilation_cache_dir", setup.cache_dir)
            # Every program, not only those compiling for over a second (JAX's default): the
            # solve compiles some 350 small programs, which otherwise every new worker
            # compiles again (docs/cluster.md, "Where the time of a dataset goes").
            jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        except OSError as e:  # an unusable cache only costs compile time
            warnings.warn(f"no compilation cache in this worker ({e})", RuntimeWarning, stacklevel=2)
    _applied = setup


def call(setup: WorkerSetup, fn: Callable[..., Any], *args: Any) -> Any:
    """The task every landing_jax job runs on a worker: `prepare(setup)`, then `fn(*args)`."""
    prepare(setup)
    return fn(*args)


def worker_info(dask_worker: Any = None) -> dict[str, Any]:
    """This worker's process id, name, CPU affinity, whether JAX's backends have started and
    the `WorkerSetup` applied (None before its first task); for `Cluster.client.run`."""
    return {"pid": os.getpid(), "name": getattr(dask_worker, "name", None),
            "cores": sorted(os.sched_getaffinity(0)), "backends_started": _backends_started(), "applied": _applied}
