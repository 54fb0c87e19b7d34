"""The cascade: warm starts from the library first, the homotopies from the origin after.

The fast path (`LandingPipeline.warm_call`) solves the whole batch; only the rows it fails
(other than bad input, which fails alone either way) go, gathered into sub-batches of one
fixed size, to the full pipeline (`LandingPipeline.__call__`), whose program is compiled only
when some batch needs it. So reliability cannot fall below the full pipeline's, and each row
says which path solved it (`LandingSolution.fast_path`).

This is host-side orchestration between two compiled programs: it needs concrete x0. Under a
JAX transformation (`jax.grad`, `jax.jit`) `landing_jax.solve` runs the full pipeline alone.

With a `mesh` (several local devices: GPUs, or host devices made with XLA_FLAGS=
--xla_force_host_platform_device_count=D) each stage splits its batch over the devices
(`jax.shard_map`, as `solve_sharded` does): paths are independent, so nothing is communicated.
"""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from .._status import Status
from ._pipeline import LandingPipeline
from ._solution import LandingSolution


@eqx.filter_jit
def run_full(pipeline: LandingPipeline, x0):
    return pipeline(x0)


@eqx.filter_jit
def _run_warm(pipeline: LandingPipeline, x0):
    return pipeline.warm_call(x0)


@eqx.filter_jit
def _run_on_mesh(fn, x0, mesh: Mesh):
    spec = PartitionSpec("batch")
    # check_vma=False: every device's rows are independent problems (see `solve_sharded`).
    return jax.shard_map(fn, mesh=mesh, in_specs=spec, out_specs=spec, check_vma=False)(x0)


def _stage(pipeline: LandingPipeline, x0, warm: bool, mesh: Mesh | None):
    fn = pipeline.warm_call if warm else pipeline
    if mesh is None or x0.shape[0] % mesh.shape["batch"]:
        return (_run_warm if warm else run_full)(pipeline, x0)
    x0 = jax.device_put(x0, NamedSharding(mesh, PartitionSpec("batch")))
    return _run_on_mesh(fn, x0, mesh)


def fallback_size(batch: int, n_devices: int = 1) -> int:
    """Return the sub-batch size of the fallback for a batch of `batch` rows (a fixed size per
    batch size, so that one compiled fallback program serves any number of failed rows), a
    multiple of `n_devices` where `batch` is."""
    size = min(batch, max(4, batch // 8))
    return -(-size // n_devices) * n_devices if batch % n_devices == 0 else size


def solve_cascade(pipeline: LandingPipeline, x0, mesh: Mesh | None = None) -> LandingSolution:
    """Return the `LandingSolution` of the padded batch x0 (B, 12): `warm_call` on every row,
    then `__call__` on the rows it failed, in sub-batches of `fallback_size(B)` rows; each
    stage split over the devices of `mesh` where given."""
    if pipeline.library is None:
        return _stage(pipeline, x0, False, mesh)
    fast = _stage(pipeline, x0, True, mesh)
    status = np.asarray(fast.status)
    bad_input = (status == Status.INVALID_INPUT) | (status == Status.SINGULAR_ATTITUDE)
    redo = np.flatnonzero((status != Status.SUCCESS) & ~bad_input)
    if redo.size == 0:
        return fast
    size = fallback_size(x0.shape[0], 1 if mesh is None else mesh.shape["batch"])
    x0 = jnp.asarray(x0)
    solution = fast
    for start in range(0, redo.size, size):
        rows = redo[start : start + size]
        # Padding rows are NaN: the pipeline reports them as bad input and never marches them,
        # so a sub-batch with few real rows costs little more than those rows.
        sub = jnp.concatenate([x0[rows], jnp.full((size - rows.size, x0.shape[1]), jnp.nan, x0.dtype)])
        # Without its library the full pipeline is one program whatever library the fast path
        # used (the library's arrays are inputs of the program, and their shape is static).
        full = dataclasses.replace(pipeline, library=None)
        slow = _stage(full, sub, False, mesh)
        solution = jax.tree.map(lambda a, b: a.at[rows].set(b[: rows.size]), solution, slow)
    return solution
