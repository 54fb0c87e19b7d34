"""The cluster: Dask distributed, started here (`local:N`) or joined at a scheduler's address.

Why Dask distributed (not Ray, not `jax.distributed`): docs/cluster.md has the measurements.
In short, on this 2-core machine it starts a 2-worker cluster in a third of Ray's time with a
third of its memory, runs every worker on loopback when asked, restarts a killed worker and
re-runs its task elsewhere, and is pure Python. `jax.distributed` is for SPMD programs with
collectives, and one lost process stops it; independent solves need neither.
"""

from __future__ import annotations

import logging
import os
from typing import Any

from .._devices import usable_cores
from ._worker import WorkerSetup, core_shares

INSTALL_HINT = "the cluster backend needs Dask distributed: pip install -e '.[cluster]'"


def _distributed():
    try:
        import distributed
    except ImportError as e:
        raise ImportError(f"{INSTALL_HINT} ({e})") from None
    return distributed


class Cluster:
    """A Dask distributed cluster that landing_jax runs its chunks on (see `connect`).

    Use it as a context manager, or call `close()`: a cluster started here (`local:N`) is shut
    down then; a joined cluster is only disconnected from.

    **Attributes:**

    - `client`: the `distributed.Client` (for anything else you want to run on the workers).
    - `setup`: the `WorkerSetup` every task applies on its worker first.
    - `address`: the scheduler's address (give it to `--cluster` in another process to join).
    """

    def __init__(self, client: Any, setup: WorkerSetup, local: Any = None):
        self.client = client
        self.setup = setup
        self._local = local

    @property
    def address(self) -> str:
        return self.client.scheduler.address

    @property
    def n_workers(self) -> int:
        """The number of workers connected now."""
        return len(self.client.scheduler_info(n_workers=-1)["workers"])

    def worker_pids(self) -> dict[str, int]:
        """{worker address: process id} of the workers connected now."""
        return self.client.run(os.getpid)

    def close(self) -> None:
        self.client.close()
        if self._local is not None:
            self._local.close()

    def __enter__(self) -> Cluster:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        kind = "local" if self._local is not None else "joined"
        return f"Cluster({kind}, {self.address}, workers={self.n_workers})"


def _driver_cache_dir() -> str | None:
    import jax

    return jax.config.jax_compilation_cache_dir or None


def connect(
    spec: str,
    *,
    cache_dir: str | os.PathLike | None = None,
    pin: bool = True,
    timeout: float = 120.0,
) -> Cluster:
    """Start or join a cluster.

    **Arguments:**

    - `spec`: `"local:N"` starts N worker processes on this machine (one thread each, on
      loopback only, restarted when they die); `"local"` starts one per usable core. Anything
      else is the address of a running Dask scheduler to join (`tcp://host:8786`, or
      `host:8786`), whose workers were started with Dask's own commands (docs/cluster.md).
    - `cache_dir`: the persistent compilation cache the workers share (a path that exists or
      can be made on every worker). Default: the driver's `jax_compilation_cache_dir`, if set;
      else the workers keep their own setting.
    - `pin`: pin each worker of a local cluster to its own share of the usable cores
      (`core_shares`), so N workers do not oversubscribe the machine. A joined cluster's workers
      keep the affinity they were started with (start them under `taskset` to pin them).
    - `timeout`: seconds to wait for the workers (local) or the scheduler (joined).

    **Returns:**
    A `Cluster`. Its workers set themselves up on their first task with the driver's
    `jax_enable_x64`, the cache and their cores (`landing_jax.cluster._worker.prepare`).
    """
    import jax

    distributed = _distributed()
    if not isinstance(spec, str) or not spec:
        raise ValueError(f"a cluster is 'local:N' or a scheduler address, not {spec!r}")
    cache = os.fspath(cache_dir) if cache_dir is not None else _driver_cache_dir()
    x64 = bool(jax.config.jax_enable_x64)
    from ..pipeline import cache_dir as programs_dir

    programs = "" if programs_dir() is None else os.fspath(programs_dir())
    if spec == "local" or spec.startswith("local:"):
        text = spec.partition(":")[2]
        try:
            n_workers = int(text) if text else usable_cores()
        except ValueError:
            raise ValueError(f"'local:N' takes a number of workers, not {text!r}") from None
        if n_workers < 1:
            raise ValueError(f"a local cluster needs at least 1 worker, not {n_workers}")
        cores = core_shares(sorted(os.sched_getaffinity(0)), n_workers) if pin else None
        local = distributed.LocalCluster(
            n_workers=n_workers, threads_per_worker=1, processes=True, host="127.0.0.1",
            dashboard_address=None, silence_logs=logging.ERROR,
        )
        try:
            client = distributed.Client(local, timeout=timeout)
            client.wait_for_workers(n_workers, timeout=timeout)
        except BaseException:
            local.close()
            raise
        return Cluster(client, WorkerSetup(x64=x64, cache_dir=cache, cores=cores, programs_dir=programs), local)
    address = spec if "://" in spec else f"tcp://{spec}"
    try:
        client = distributed.Client(address, timeout=timeout)
    except OSError as e:
        raise OSError(f"cannot join the cluster at {address}: {e}") from None
    return Cluster(client, WorkerSetup(x64=x64, cache_dir=cache, cores=None, programs_dir=programs))
