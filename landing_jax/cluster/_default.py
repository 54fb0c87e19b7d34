"""The default solve of a cluster task: `landing_jax.solve`, splitting each chunk as the driver would.

Why: `landing_jax.solve` splits a batch into concurrent sub-batches, one per usable core of its
process (`workers`), and the answers depend on that split beyond rounding: a row's cascade can
end on another extremal (measured: costs up to 0.31 apart on 512 paths, docs/cluster.md). A
worker pinned to one core would split a chunk otherwise than the driver's process, and two
workers with different cores otherwise than each other. With the driver's `workers` fixed for
every task, each chunk is solved as a single-process run on the driver's machine solves it,
whichever worker runs it (on a one-core worker the sub-batches share its core, which measured
as fast as one program there).
"""

import functools

from .._concurrent import default_workers
from ..pipeline import solve


def default_solve() -> functools.partial:
    """Return `landing_jax.solve` with `workers` set to this process's default."""
    return functools.partial(solve, workers=default_workers())
