"""`solve`: the paper's method end to end, for one state or a batch, behind every door.

Every way in runs the same cascade (`_cascade`) through the same compiled programs
(`_programs`): concrete arrays, `jax.grad`, `jax.jvp`, `jax.vmap`, `jax.jit`, one device or a
mesh. Under a transformation the cascade, which looks at concrete values to choose what to
solve next, runs as a host callback (`jax.pure_callback`) on the concrete inputs; its
extremals then enter `LandingPipeline.conclude`, which is differentiable by the implicit
function theorem at each converged extremal. So the primal values are those of `solve` on
concrete arrays, and the derivative is the derivative of the extremal that `solve` returns:
the gradient of the cost is lambda(0).
"""

import dataclasses
import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import ArrayLike

from .._batching import _validated_x0
from .._concurrent import map_concurrently
from .._status import Status
from ._cascade import _concat, _take, cascade
from ._config import Homotopy, LandingProblem, WarmStart
from ._execution import Execution, default_execution, for_concurrency
from ._programs import compile_in_background, fields_of, is_dynamic, program
from ._solution import LandingSolution
from ._stages import Candidates, Extremals, LandingPipeline


@functools.cache
def default_problem() -> LandingProblem:
    """The shipped problem: the paper's quadrotor, the shipped t_f network, 81 nodes."""
    return LandingProblem()


@functools.cache
def default_warm_start() -> WarmStart:
    """The shipped warm start: the shipped library of 511 solved landings."""
    return WarmStart()


@functools.cache
def _bare_warm_start() -> WarmStart:
    return WarmStart(library=None, check=None)


def _shard(fn, mesh):
    """`fn(pipeline, *arrays)` with the arrays' rows split over the devices of `mesh`."""
    if mesh is None:
        return fn
    spec = jax.sharding.PartitionSpec("batch")

    def sharded(pipeline, *arrays):
        # Only arrays enter shard_map (the pipeline holds functions too: the MLP's activation);
        # check_vma=False: every device's rows are independent problems; nothing is shared.
        dynamic, static = eqx.partition(pipeline, eqx.is_array)
        body = lambda d, *a: fn(eqx.combine(d, static), *a)
        return jax.shard_map(body, mesh=mesh, in_specs=(jax.sharding.PartitionSpec(),) + (spec,) * len(arrays),
                             out_specs=spec, check_vma=False)(dynamic, *arrays)

    return sharded


def _screen(pipeline: LandingPipeline, x0):
    clean = jnp.nan_to_num(x0)
    return pipeline.problem.tf_predictor(clean), pipeline.warm.library.far_ratio(pipeline.problem.model, clean)


def _pad_candidates_np(c: Candidates) -> Candidates:
    """`pad_candidates` on the host (no program): the first node repeated to 2N - 1 nodes."""
    n = c.tau.shape[1]
    rep = lambda a: np.concatenate([np.repeat(np.asarray(a)[:, :1], n - 1, axis=1), np.asarray(a)], axis=1)
    return eqx.tree_at(lambda c: (c.tau, c.y, c.f), c, (rep(c.tau), rep(c.y), rep(c.f)))


#: The most rows of a call that runs the fast path's unoptimised executables where they alone
#: are ready (`Program.quick`, a fresh machine's first minute): they run 3.2x slower, so a
#: longer call is better off waiting the 30 s or so of the optimised compiles (docs/history.md 23).
QUICK_ROWS = 64


class Stages:
    """The compiled programs of one configuration (`LandingPipeline`, `Execution`, dtype),
    behind the calls the cascade makes: `warm(x0, turn, budget)` and `full(x0)` return
    `Extremals` of `execution.rows` (`fallback_rows`) rows; `conclude(x0, e)` the solution.
    With `quick`, the calls run the unoptimised executables where those alone are ready, and
    `start` plans them (`Program.quick`)."""

    def __init__(self, pipeline: LandingPipeline, execution: Execution, dtype, quick: bool = False):
        self.pipeline = pipeline
        self.quick = quick
        # What the programs do not read stays out of their identity, so that one compiled
        # program serves every value of it: the cheapest-extremal check (the host's cascade
        # reads it), and, but for `conclude`, the returned samples (a user's most common change).
        unchecked = eqx.tree_at(lambda p: p.warm.check, pipeline, None, is_leaf=lambda x: x is None)
        # `conclude` reads neither the warm start nor the homotopies: one program of it serves
        # the fast path, the full pipeline and every homotopy (and so does its derivative).
        self.concluding = dataclasses.replace(pipeline, warm=_bare_warm_start(),
                                              problem=dataclasses.replace(pipeline.problem, homotopy=Homotopy()))
        self.search = eqx.tree_at(lambda p: p.problem, unchecked, dataclasses.replace(pipeline.problem, n_times=2))
        d = execution.devices
        rows, fallback = execution.rows * d, execution.fallback_rows * d
        self.rows, self.fallback_rows = rows, fallback  # every device's rows, in each call
        n_nodes, k = pipeline.problem.n_nodes, pipeline.warm.neighbours
        shape = lambda *s, dt=dtype: jax.ShapeDtypeStruct(s, jnp.dtype(dt))
        x0, idx = shape(rows, 12), shape(rows, dt=jnp.int32)
        kr, ints = k * rows, jnp.int32
        cand = lambda n: Candidates(x0=x0, in_status=idx, tau=shape(kr, n), y=shape(kr, n, 24), f=shape(kr, n, 24),
                                    p=shape(kr, 1), status=shape(kr, dt=ints), error=shape(kr),
                                    iterations=shape(kr, dt=ints), march_x0=shape(kr, 12), cand_tf=shape(kr),
                                    cand_turn=shape(kr), cand_valid=shape(kr, dt=bool),
                                    march_iterations=shape(kr, dt=ints), march_steps=shape(kr, dt=ints))
        m = 2 * n_nodes - 1
        ext = Extremals(tau=shape(rows, m), y=shape(rows, m, 24), p=shape(rows, 1), status=idx, cost=shape(rows),
                        turn=shape(rows), error=shape(rows), iterations=idx, homotopy_steps=idx, candidate=idx,
                        fast=shape(rows, dt=bool))
        mesh, cache = execution.mesh, execution.cache
        make = lambda name, fn, args, result, p=self.search, quick=False: program(
            name, _shard(fn, mesh), (p,) + args, result, cache, quick)
        self.programs = {}
        if pipeline.warm.library is not None:
            # What the cheapest-extremal check reads of each row: one compiled program, kept in
            # the cache like the stages (run eagerly, its operations compiled one by one took
            # 2.5 s and 1.6 s in each new process, more than loading every stage).
            self.programs["screen"] = make("screen", lambda p, x: _screen(p, x), (x0,), tuple)
            # The fast path's programs are `quick`: on a fresh machine they are first compiled
            # unoptimised, so that the first landing and the states after it need not wait for
            # XLA's optimised compiles (front's alone took 27 s; docs/history.md 23).
            self.programs["front"] = make("front", lambda p, x, t, b, o: p.front(x, t, b, o),
                                          (x0, idx, idx, shape(rows, 13)), fields_of(Candidates), quick=True)
            self.programs["assess"] = make("assess", lambda p, c: p.assess(c), (cand(m),), fields_of(Extremals),
                                           quick=True)
        self.programs["conclude"] = make("conclude", lambda p, x, e: p.conclude(x, e), (x0, ext),
                                         fields_of(LandingSolution), self.concluding, quick=True)
        if pipeline.warm.library is not None:
            self.programs["refine"] = make("refine", lambda p, c: p.refine(c), (cand(n_nodes),), fields_of(Candidates),
                                           quick=True)
        self.programs["full"] = make("full", lambda p, x: p.full(x), (shape(fallback, 12),), fields_of(Extremals))
        self.full_budget = pipeline.warm.march.full_budget(pipeline.warm.attempts)

    def start(self):
        """Compile (or load) every program in the background: those every call needs first,
        then, at a lower priority, the finer-mesh stage and (behind the fast path) the full
        pipeline. Where `quick` and the disk cache lacks them, the fast path's programs are
        first compiled unoptimised, and then optimised in that order: front (most of a call's
        time), assess, conclude and refine, and then the full pipeline, which has no
        unoptimised form, so a call that needs it waits for it (`Program.quick`,
        `compile_in_background`)."""
        later = ("refine", "full") if self.pipeline.warm.library is not None else ()
        compile_in_background([p for k, p in self.programs.items() if k not in later],
                              [self.programs[k] for k in later], quick=self.quick)

    def screen(self, x0) -> dict:
        """The t_f network's prediction and the library's `far_ratio` of x0 (the rows of one
        program), as NumPy arrays: what the cheapest-extremal check reads besides the extremals."""
        tf_pred, far_ratio = self.programs["screen"](self.search, x0)
        return {"tf_pred": np.asarray(tf_pred), "far_ratio": np.asarray(far_ratio)}

    def front(self, x0, turn, budget, own=None) -> Candidates:
        """`LandingPipeline.front` of one program's rows (`own` None: NaN, none known)."""
        if own is None:
            own = np.full((x0.shape[0], 13), np.nan, x0.dtype)
        return self.programs["front"](self.search, x0, turn, budget, own, quick=self.quick)

    def warm(self, x0, turn, budget, own=None) -> Extremals:
        """The fast path's `Extremals` of x0 (one program's rows) from the library landings of
        class `turn`, each row within its trial `budget`; `own`: (t_f, lambda(0)) of the
        extremal each row has already (`LandingPipeline.front`; None: none)."""
        c = self.front(x0, turn, budget, own)
        if self._refines() and np.any(np.asarray(c.status) == Status.TOLERANCE_NOT_MET):
            c = self.programs["refine"](self.search, c, quick=self.quick)
        else:  # the same result as `refine` where no row needs it, without its program
            c = _pad_candidates_np(c)
        return self.programs["assess"](self.search, c, quick=self.quick)

    def warm_rows(self, x0, turn, budget, own, workers: int) -> dict:
        """`warm` of x0 (any number of rows) in programs of `rows` rows, `workers` at a time, as
        one dict of NumPy arrays of the `Extremals` fields, rows in input order.

        The finer-mesh solve (`refine`) runs on the rows that need it gathered from every
        program into full ones (`_refine_packed`), not in each program that has one: on 256 S0
        states, 68 rows in 27 of the 32 programs needed it (docs/history.md 24.4)."""
        size, n = self.rows, x0.shape[0]
        pad = -n % size
        x0 = np.concatenate([x0, np.full((pad, 12), np.nan, x0.dtype)])
        turn, budget = (np.concatenate([a, np.zeros(pad, a.dtype)]) for a in (turn, budget))
        own = np.concatenate([own, np.full((pad, 13), np.nan, own.dtype)])
        blocks = [slice(s, s + size) for s in range(0, n + pad, size)]
        front = lambda b: jax.tree.map(np.asarray, self.front(x0[b], turn[b], budget[b], own[b]))
        cands = map_concurrently(front, blocks, workers)
        cands = self._refine_packed(cands, workers)
        assess = lambda c: _take(self.programs["assess"](self.search, c, quick=self.quick), slice(0, size))
        return {k: v[:n] for k, v in _concat(map_concurrently(assess, cands, workers)).items()}

    def _refines(self) -> bool:
        return self.pipeline.warm.refine_fraction > 0

    def _refine_packed(self, cands: list, workers: int) -> list:
        """`refine` of every program's `Candidates` in `cands` (NumPy), on the rows that need it
        gathered into full programs: each row is refined alone in its own solve whatever its
        program holds (`LandingPipeline._refine`), so the result is the same row for row."""
        padded = [_pad_candidates_np(c) for c in cands]
        if not self._refines():
            return padded
        whole = jax.tree.map(lambda *a: np.concatenate(a), *cands)
        need = np.flatnonzero(whole.status == Status.TOLERANCE_NOT_MET)
        if not need.size:
            return padded
        width, per = cands[0].status.shape[0], cands[0].x0.shape[0]  # candidate rows, x0 rows
        candidate_fields = [f.name for f in dataclasses.fields(Candidates) if f.name not in ("x0", "in_status")]

        def one(rows):
            # Padding: copies of the first row marked verified, which `refine` leaves as they are.
            full = np.concatenate([rows, np.full(width - rows.size, rows[0])])
            part = {name: getattr(whole, name)[full] for name in candidate_fields}
            part["status"][rows.size :] = Status.SUCCESS
            # `refine` reads x0 for its dtype only: the march's x0 (x0's own where k = 1).
            c = Candidates(x0=part["march_x0"][:per], in_status=np.zeros(per, np.int32), **part)
            return jax.tree.map(lambda a: np.asarray(a)[: rows.size],
                                self.programs["refine"](self.search, c, quick=self.quick))

        groups = [need[i : i + width] for i in range(0, need.size, width)]
        out = jax.tree.map(lambda *a: np.concatenate(a), *padded)
        out = jax.tree.map(np.array, out)  # writable
        for rows, refined in zip(groups, map_concurrently(one, groups, workers)):
            for name in candidate_fields:
                getattr(out, name)[rows] = getattr(refined, name)
        return [jax.tree.map(lambda a: a[i * width : (i + 1) * width] if a.shape[0] == whole.status.shape[0]
                             else a[i * per : (i + 1) * per], out) for i in range(len(cands))]

    def full(self, x0) -> Extremals:
        return self.programs["full"](self.search, x0)

    def conclude(self, x0, e) -> LandingSolution:
        return self.programs["conclude"](self.concluding, x0, e, quick=self.quick)


def _resolve(problem, warm_start, execution, library):
    problem = default_problem() if problem is None else problem
    warm = default_warm_start() if warm_start is None else warm_start
    if library is not _UNSET:
        warm = eqx.tree_at(lambda w: w.library, warm, library, is_leaf=lambda x: x is None)
    execution = for_concurrency(default_execution() if execution is None else execution)
    return problem, warm, execution


_UNSET = object()


def _extremals_host(stages: Stages, execution: Execution, x0: np.ndarray) -> dict:
    """The cascade's extremals of x0 (concrete, padded to a multiple of the program size)."""
    warm = stages.pipeline.warm
    fast = warm.library is not None
    tf_pred = far_ratio = None
    if warm.check is not None and fast:
        size = stages.rows
        parts = map_concurrently(lambda s: stages.screen(x0[s : s + size]), range(0, x0.shape[0], size),
                                 execution.workers)
        tf_pred = np.concatenate([p["tf_pred"] for p in parts])
        far_ratio = np.concatenate([p["far_ratio"] for p in parts])
    return cascade(stages, x0, execution, warm.check, tf_pred, fast=fast, far_ratio=far_ratio)


@eqx.filter_jit
def _conclude_traced(pipeline: LandingPipeline, x0, e: Extremals) -> LandingSolution:
    # One jit-compiled function for every call under a transformation (the forward, and JAX's
    # derivative programs of it, compiled once per configuration and size).
    return pipeline.conclude(x0, e)


def _conclude_all(stages: Stages, execution: Execution, x0, e: dict, traced: bool) -> LandingSolution:
    size = execution.rows * execution.devices
    starts = range(0, x0.shape[0], size)
    ext = lambda s: Extremals(**{k: v[s : s + size] for k, v in e.items()})
    if traced:
        parts = [_conclude_traced(stages.concluding, x0[s : s + size], ext(s)) for s in starts]
        return jax.tree.map(lambda *a: jnp.concatenate(a), *parts)
    parts = map_concurrently(lambda s: stages.conclude(x0[s : s + size], ext(s)), starts, execution.workers)
    # Joined in NumPy: eager JAX concatenations and slices compile once per field and batch
    # size, about 35 small programs (some 1-2 s) in each new process and at each new size.
    return jax.tree.map(lambda *a: np.concatenate([np.asarray(p) for p in a]), *parts)


def solve(x0: ArrayLike, problem: LandingProblem | None = None, warm_start: WarmStart | None = None,
          execution: Execution | None = None, *, library=_UNSET) -> LandingSolution:
    """Solve the optimal landing problem from x0 of shape (12,) or (B, 12).

    The fast path (warm starts from solved landings, `WarmStart`) first, with a check that
    the kept extremal is the cheapest found; the paper's homotopies from the origin on the
    rows it fails (`landing_jax.pipeline._cascade`). Any batch runs through compiled programs
    of one size, compiled once per machine (kept in the user's cache folder, `_programs`),
    and every program a call may need is compiled at the first call, in the background.

    Differentiable and transformable: `jax.grad`, `jax.jvp`, `jax.vmap` and `jax.jit` of any
    output with respect to x0, or to the arrays of `problem.model` (mass, inertia), run the
    same cascade and differentiate its extremals by the implicit function theorem (not the
    Newton iterations); e.g. `jax.grad(lambda x: solve(x).cost.sum())(x0)` equals lambda(0)
    up to the discretisation error. Failed rows have zero gradient.

    **Arguments:**

    - `x0`: the initial states, (12,) or (B, 12). Rows with bad values (NaN/inf, |theta| near
      pi/2) fail alone with a status; a wrong shape raises ValueError.
    - `problem`: the problem and its numerics (`LandingProblem`; default: the shipped one).
    - `warm_start`: the fast path (`WarmStart`; default: the shipped library).
    - `execution`: how the batch runs on this machine (`Execution`; default:
      `default_execution()`, resolved once from the machine). It changes no answer.
    - `library`: shorthand to replace `warm_start.library` (None: the full pipeline alone).

    **Returns:**
    A `LandingSolution` with a leading batch axis (B = 1 for a single state), rows in input
    order; outside a transformation its arrays are on the default device.
    """
    x0 = _validated_x0(x0)
    problem, warm, execution = _resolve(problem, warm_start, execution, library)
    pipeline = LandingPipeline(problem, warm, execution.linear_solver, execution.compaction)
    batch = x0.shape[0]
    stages = Stages(pipeline, execution, x0.dtype, quick=batch <= QUICK_ROWS)
    stages.start()
    size = execution.rows * execution.devices
    padded = -(-batch // size) * size
    leaves = jax.tree.leaves(eqx.filter((x0, problem), is_dynamic))
    traced = any(isinstance(leaf, jax.core.Tracer) for leaf in leaves)
    if not traced:
        x0_np = np.concatenate([np.asarray(x0), np.full((padded - batch, 12), np.nan, x0.dtype)])
        e = _extremals_host(stages, execution, x0_np)
        # One transfer to JAX arrays (on the default device), which compiles nothing.
        return jax.device_put(jax.tree.map(lambda a: a[:batch], _conclude_all(stages, execution, x0_np, e, False)))
    x0p = jnp.concatenate([x0, jnp.full((padded - batch, 12), jnp.nan, x0.dtype)])
    e = _extremals_traced(stages, problem, execution, x0p)
    return jax.tree.map(lambda a: a[:batch], _conclude_all(stages, execution, x0p, e, True))


def _extremals_traced(stages: Stages, problem: LandingProblem, execution: Execution, x0p) -> dict:
    """The cascade's extremals under a transformation: a host callback on the concrete x0 and
    problem arrays (nothing here is differentiated: `conclude` differentiates the result)."""
    dynamic, static = eqx.partition(problem, is_dynamic)
    dynamic = jax.lax.stop_gradient(jax.tree.map(jnp.asarray, dynamic))
    rows, m = x0p.shape[0], 2 * problem.n_nodes - 1
    f, i = x0p.dtype, jnp.int32
    shapes = dict(tau=((rows, m), f), y=((rows, m, 24), f), p=((rows, 1), f), status=((rows,), i),
                  cost=((rows,), f), turn=((rows,), f), error=((rows,), f), iterations=((rows,), i),
                  homotopy_steps=((rows,), i), candidate=((rows,), i), fast=((rows,), bool))
    out_shapes = {k: jax.ShapeDtypeStruct(s, d) for k, (s, d) in shapes.items()}

    def host(x0_concrete, dynamic_concrete):
        this = eqx.combine(dynamic_concrete, static)
        this_stages = Stages(eqx.tree_at(lambda p: p.problem, stages.pipeline, this), execution, x0_concrete.dtype,
                             stages.quick)
        e = _extremals_host(this_stages, execution, np.asarray(x0_concrete))
        return {k: np.asarray(e[k], out_shapes[k].dtype) for k in shapes}

    return jax.pure_callback(host, out_shapes, jax.lax.stop_gradient(x0p), dynamic, vmap_method="sequential")



def solve_sharded(x0: ArrayLike, mesh=None, problem: LandingProblem | None = None,
                  warm_start: WarmStart | None = None, execution: Execution | None = None, *,
                  library=_UNSET) -> LandingSolution:
    """`solve` with the rows of every program split over the devices of `mesh` (default: every
    local device, `batch_mesh()`): the same cascade and the same answers, row for row."""
    from ._execution import batch_mesh

    execution = default_execution() if execution is None else execution
    execution = dataclasses.replace(execution, mesh=batch_mesh() if mesh is None else mesh)
    return solve(x0, problem, warm_start, execution, library=library)
