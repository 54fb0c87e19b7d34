"""Datasets and large batches on a cluster of worker processes (Dask distributed), on one
machine or many: `pip install -e '.[cluster]'`. See docs/cluster.md.

- `connect("local:N")` starts N pinned worker processes here; `connect(address)` joins a
  running Dask scheduler.
- `generate_dataset(out_dir, n_paths, cluster=...)`: `landing_jax.data.generate_dataset`, one
  chunk per task, written by the workers.
- `solve_many(x0, cluster=...)`: `landing_jax.solve` on a batch of any size, in chunks.
"""

from ._dataset import generate_dataset
from ._engine import Cluster, connect
from ._solve import solve_many
from ._worker import WorkerSetup, core_shares

__all__ = ["Cluster", "WorkerSetup", "connect", "core_shares", "generate_dataset", "solve_many"]
