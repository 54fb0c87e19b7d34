"""The cascade: warm starts from the library first, the homotopies from the origin after.

The fast path (`LandingPipeline.warm_call`) solves the whole batch, and once more, from the
library landings that turn the other way in yaw, the rows whose solution turns far
(`LandingPipeline.warm_other_way`) or that it failed (`solve_fast`); only the rows it fails
(other than bad input, which fails alone either way) go, gathered into sub-batches of one
fixed size, to the full pipeline (`LandingPipeline.__call__`), whose program is compiled only
when some batch needs it. So reliability cannot fall below the full pipeline's, and each row
says which path solved it (`LandingSolution.fast_path`).

This is host-side orchestration between compiled programs: it needs concrete x0. The fast path
itself runs as three (`warm_front`: the marches and the N-node solve; `warm_refine`: the
(2N - 1)-node solve, compiled and run only when some row is above tol; `warm_conclude`: checks
and choice), so that a first call compiles no solver that its batch does not use, and no
single program is as large (compile time and peak memory). Under a JAX transformation
(`jax.grad`, `jax.jit`) `landing_jax.solve` runs the full pipeline alone.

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

from .._batching import pad_nan_rows
from .._status import Status
from ._pipeline import LandingPipeline, pad_candidates
from ._sharding import for_devices
from ._solution import LandingSolution


@eqx.filter_jit
def _run(fn, *args):
    return fn(*args)


def run_full(pipeline: LandingPipeline, x0):
    """The full pipeline (`LandingPipeline.__call__`) on x0, jit-compiled."""
    return _run(pipeline, x0)


@eqx.filter_jit
def _run_on_mesh(fn, args, mesh: Mesh):
    spec = PartitionSpec("batch")
    # check_vma=False: every device's rows are independent problems (see `solve_sharded`).
    return jax.shard_map(fn, mesh=mesh, in_specs=(spec,) * len(args), out_specs=spec,
                         check_vma=False)(*args)


def _call(fn, args, mesh: Mesh | None):
    """Run the jit-compiled `fn(*args)`, split over the devices of `mesh` where given (every
    array of args has the batch axis first)."""
    if mesh is None:
        return _run(fn, *args)
    sharding = NamedSharding(mesh, PartitionSpec("batch"))
    args = jax.tree.map(lambda a: jax.device_put(a, sharding), args)
    return _run_on_mesh(fn, args, mesh)


def _warm_stages(pipeline: LandingPipeline, x0, turn, budget, mesh: Mesh | None) -> LandingSolution:
    """`warm_call` as three programs: `warm_front`, then `warm_refine` only where some row needs
    the (2N - 1)-node solve (else `pad_candidates`, which gives the same result: a first landing
    rarely needs that solve, and skips compiling it), then `warm_conclude`."""
    c = _call(pipeline.warm_front, (x0, turn, budget), mesh)
    if pipeline.warm_refine_fraction > 0:
        needs = bool(np.any(np.asarray(c.status) == Status.TOLERANCE_NOT_MET))
        c = _call(pipeline.warm_refine if needs else pad_candidates, (c,), mesh)
    return _call(pipeline.warm_conclude, (c,), mesh)


def _stage(pipeline: LandingPipeline, x0, warm: bool, mesh: Mesh | None, turn=None, budget=None):
    """Run the fast path (`_warm_stages`, with `turn`, zeros by default, and the trial budget
    `budget`, all of them by default: arrays, so that one program serves both fast-path
    solves) or `__call__` on x0, split over `mesh` where given."""
    sharded = mesh is not None and x0.shape[0] % mesh.shape["batch"] == 0
    if sharded:
        pipeline = for_devices(pipeline, mesh)
    mesh = mesh if sharded else None
    if not warm:
        return _call(pipeline, (x0,), mesh)
    batch = x0.shape[0]
    turn = jnp.zeros(batch, jnp.int32) if turn is None else jnp.asarray(turn, jnp.int32)
    every = pipeline.warm_control.full_budget(pipeline.warm_attempts)
    budget = jnp.full(batch, every, jnp.int32) if budget is None else jnp.asarray(budget, jnp.int32)
    return _warm_stages(pipeline, x0, turn, budget, mesh)


def other_way_rows(pipeline: LandingPipeline, x0, first: LandingSolution):
    """Return (rows, turn): the rows of x0 that get the second fast-path solve, and the yaw-turn
    direction (+-1) its landings are drawn from: the rows whose first solution turns by more
    than `pipeline.warm_other_way` in yaw (the other way round from it), and the rows it failed
    for a reason other than bad input (the other way round from their nearest landing)."""
    status = np.asarray(first.status)
    bad_input = (status == Status.INVALID_INPUT) | (status == Status.SINGULAR_ATTITUDE)
    success = np.asarray(first.success)
    x = np.asarray(first.x)
    turn = np.where(success, x[:, -1, 8] - x[:, 0, 8], 0.0)  # failed rows hold NaN paths
    library = pipeline.library
    nearest = np.asarray(library.nearest(pipeline.model, jnp.asarray(np.nan_to_num(x0)), 1))[:, 0]
    nearest_turn = np.asarray(library.yaw_turn)[nearest]
    far = success & (np.abs(turn) > pipeline.warm_other_way)
    failed = ~success & ~bad_input
    direction = np.where(success, -np.sign(turn), np.where(nearest_turn >= 0, -1, 1))
    rows = np.flatnonzero(far | failed)
    return rows, direction[rows].astype(np.int32)


def keep_cheaper(first: LandingSolution, rows, second: LandingSolution, offset: int) -> LandingSolution:
    """Return `first` with row rows[i] replaced by `second`'s row i where that is verified and
    `first`'s is not or costs more; a replaced row's `candidate` is `offset` + its candidate."""
    ok = np.asarray(second.success)[: rows.size]
    first_ok = np.asarray(first.success)[rows]
    cheaper = ok & ~(first_ok & (np.asarray(first.cost)[rows] <= np.asarray(second.cost)[: rows.size]))
    take, source = rows[cheaper], np.flatnonzero(cheaper)
    second = eqx.tree_at(lambda s: s.candidate, second, second.candidate + offset)
    return jax.tree.map(lambda a, b: jnp.asarray(a).at[take].set(jnp.asarray(b)[source]), first, second)


def second_solve(pipeline: LandingPipeline, x0, first: LandingSolution, mesh: Mesh | None = None):
    """Return (rows, solution) of the fast path's second solve after `first`: `warm_call` on the
    rows `other_way_rows` picks, gathered into one batch of B rows (padded with NaN rows, which
    fail alone as bad input and cost little), from the landings that turn the other way, with
    `warm_other_way_trials` trials; solution is None where no row needs it."""
    rows, turn = other_way_rows(pipeline, np.asarray(x0), first)
    if rows.size == 0:
        return rows, None
    pad = x0.shape[0] - rows.size
    sub = pad_nan_rows(jnp.asarray(x0)[rows], x0.shape[0])
    second = _stage(pipeline, sub, True, mesh, np.concatenate([turn, np.zeros(pad, np.int32)]),
                    np.full(x0.shape[0], pipeline.warm_other_way_trials, np.int32))
    return rows, second


def solve_fast(pipeline: LandingPipeline, x0, mesh: Mesh | None = None) -> LandingSolution:
    """Return the fast path's `LandingSolution` of the batch x0 (B, 12): `warm_call` on every
    row, then (unless `warm_other_way` is None) `second_solve`; per row the cheaper verified
    solution."""
    first = _stage(pipeline, x0, True, mesh)
    if pipeline.warm_other_way is None:
        return first
    rows, second = second_solve(pipeline, x0, first, mesh)
    return first if second is None else keep_cheaper(first, rows, second, pipeline.warm_neighbours)


def fallback_size(batch: int, n_devices: int = 1) -> int:
    """Return the sub-batch size of the fallback for a batch of `batch` rows (a fixed size per
    batch size, so that one compiled fallback program serves any number of failed rows), a
    multiple of `n_devices` where `batch` is."""
    size = min(batch, max(4, batch // 8))
    return -(-size // n_devices) * n_devices if batch % n_devices == 0 else size


def solve_cascade(pipeline: LandingPipeline, x0, mesh: Mesh | None = None) -> LandingSolution:
    """Return the `LandingSolution` of the padded batch x0 (B, 12): the fast path
    (`solve_fast`) on every row, then `__call__` on the rows it failed, in sub-batches of
    `fallback_size(B)` rows; each stage split over the devices of `mesh` where given."""
    if pipeline.library is None:
        return _stage(pipeline, x0, False, mesh)
    fast = solve_fast(pipeline, x0, mesh)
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
        sub = pad_nan_rows(x0[rows], size)
        # Without its library the full pipeline is one program whatever library the fast path
        # used (the library's arrays are inputs of the program, and their shape is static).
        full = dataclasses.replace(pipeline, library=None)
        slow = _stage(full, sub, False, mesh)
        solution = jax.tree.map(lambda a, b: a.at[rows].set(b[: rows.size]), solution, slow)
    return solution
