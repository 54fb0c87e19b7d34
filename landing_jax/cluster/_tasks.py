"""Chunks as tasks: submit them all, yield each result as it finishes, stop cleanly on an error.

Dask re-runs the task of a worker that dies on another worker (a task that has killed
`distributed.scheduler.allowed-failures` + 1 workers, 4 by default, fails with
`KilledWorker`: a chunk that crashes every process it runs in is a bug, not bad luck).
"""

from __future__ import annotations

import uuid
from collections.abc import Callable, Iterable, Iterator
from typing import Any

from ._engine import Cluster, _distributed
from ._worker import call


def _as_numpy(args: tuple) -> tuple:
    """`args` with every JAX array a NumPy array: a task's arguments are unpickled on the worker
    before `call` sets it up, and a float64 JAX array unpickled there before `jax_enable_x64` is
    on comes back as float32 (the t_f network of a `LandingProblem` did: the worker compiled its
    own programs, and its answers differed from the driver's by 2e-9). NumPy keeps the dtype."""
    import equinox as eqx
    import jax
    import numpy as np

    return jax.tree.map(lambda leaf: np.asarray(leaf) if eqx.is_array(leaf) and not isinstance(leaf, np.ndarray)
                        else leaf, args)


def run_unordered(cluster: Cluster, fn: Callable[..., Any], items: Iterable[tuple], name: str
                  ) -> Iterator[Any]:
    """Run `fn(*args)` on the workers for each `args` of `items`, one task each; yield the
    results in the order they finish. A task's exception is raised here (the other tasks are
    cancelled; chunks already written stay written), and so is the end of the iteration early:
    leaving the loop cancels what has not run."""
    distributed = _distributed()
    token = uuid.uuid4().hex[:8]
    futures = [
        cluster.client.submit(call, cluster.setup, fn, *_as_numpy(args), key=f"landing-jax-{name}-{i:05d}-{token}",
                              pure=False)
        for i, args in enumerate(items)
    ]
    try:
        for future in distributed.as_completed(futures):
            try:
                result = future.result()
            except distributed.KilledWorker as e:
                raise RuntimeError(
                    f"a {name} task ended every worker it ran on ({e}): it crashes the process "
                    "(out of memory?); the tasks finished so far are kept"
                ) from None
            yield result
    finally:
        cluster.client.cancel([f for f in futures if not f.done()])
