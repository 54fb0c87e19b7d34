"""The batch split over devices: `solve_sharded(x0)` runs the pipeline on every local device.

Paths are independent, so each device solves its own slice of the batch (`jax.shard_map` over
a one-axis mesh named "batch"); nothing is communicated but the inputs and the results.

Multi-host (several machines, each with its devices): start every process with
`jax.distributed.initialize(coordinator_address, num_processes, process_id)` before anything
else, build the mesh over `jax.devices()` (all processes' devices), and make the global input
with `jax.make_array_from_process_local_data(NamedSharding(mesh, P("batch")), local_x0)`, each
process passing its own rows; `solve_sharded(global_x0, mesh=mesh)` then returns global arrays
whose local shards (`.addressable_shards`) each process saves. The dataset generator's chunks
(`landing_jax.data`) are the simpler alternative: one independent process per chunk range.
"""

import dataclasses

import equinox as eqx
import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec
from jaxtyping import ArrayLike

from .._batching import _validated_x0, pad_rows
from ..bvp._linear import LapackStaircase, default_staircase
from ._pipeline import LandingPipeline, _resolve_pipeline
from ._solution import LandingSolution


def batch_mesh(devices=None) -> Mesh:
    """Return a one-axis mesh named "batch" over `devices` (default: all of `jax.devices()`)."""
    devices = jax.devices() if devices is None else list(devices)
    return Mesh(np.array(devices), ("batch",))


def at_once(pipeline: LandingPipeline, platforms) -> LandingPipeline:
    """`pipeline` as it must run when several of its programs run at once on devices of
    `platforms` (several devices, or host threads on one): on CPUs with chunked LAPACK calls, since
    whole-batch LAPACK calls running at once deadlock XLA's CPU backend
    (`landing_jax.bvp._lapack`); elsewhere unchanged."""
    if not all(platform == "cpu" for platform in platforms):
        return pipeline
    linear = default_staircase(concurrent=True) if pipeline.linear_solver is None else pipeline.linear_solver
    if isinstance(linear, LapackStaircase):
        linear = dataclasses.replace(linear, chunked=True)
    return dataclasses.replace(pipeline, linear_solver=linear)


def for_devices(pipeline: LandingPipeline, mesh: Mesh) -> LandingPipeline:
    """`pipeline` as it must run on the devices of `mesh` (`at_once` where there are several)."""
    if mesh.size > 1:
        return at_once(pipeline, [d.platform for d in mesh.devices.flat])
    return pipeline


@eqx.filter_jit
def _run_sharded(pipeline: LandingPipeline, x0, mesh: Mesh):
    spec = PartitionSpec("batch")
    # check_vma=False: the solver's loops carry per-path state only; every device's slice is
    # an independent problem, so there is nothing to check across devices.
    return jax.shard_map(pipeline, mesh=mesh, in_specs=spec, out_specs=spec, check_vma=False)(x0)


def solve_sharded(
    x0: ArrayLike, mesh: Mesh | None = None, pipeline: LandingPipeline | None = None, **options
) -> LandingSolution:
    """Solve like `landing_jax.solve`, with the batch split evenly over the devices of `mesh`.

    Returns the same `LandingSolution` (rows in input order) as `solve` on one device. The
    batch is padded to a multiple of the device count with copies of its last row, which are
    dropped from the result.
    """
    x0 = _validated_x0(x0)
    mesh = batch_mesh() if mesh is None else mesh
    pipeline = for_devices(_resolve_pipeline(pipeline, options), mesh)
    n_dev = mesh.shape["batch"]
    batch = x0.shape[0]
    x0 = pad_rows(x0, -(-batch // n_dev) * n_dev)
    x0 = jax.device_put(x0, NamedSharding(mesh, PartitionSpec("batch")))
    solution = _run_sharded(pipeline, x0, mesh)
    return jax.tree.map(lambda a: a[:batch], solution)
