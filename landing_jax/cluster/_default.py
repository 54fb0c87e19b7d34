"""The default solve of a cluster task: `landing_jax.solve` itself.

`landing_jax.solve` runs every batch through compiled programs of a fixed number of rows
(`Execution.rows`), whatever its size and however many programs run at once, so a row's answer
does not depend on the worker, its cores or the chunk it is in: a chunk is solved on any worker
as a single-process run solves it (tests/test_cluster.py checks it bit for bit).
"""

from ..pipeline import solve


def default_solve():
    """Return the solve a cluster task runs by default (`landing_jax.solve`)."""
    return solve
