"""The batched collocation solver: damped chord Newton, then mesh refinement rounds.

Round 0 solves every active path on its given mesh (`ChordNewton`); each later round re-solves
the paths whose error estimate is above tol, on a mesh of the same size that equidistributes
it. The rounds are themselves a batched iteration (init / step / terminate), so one loop over
rounds runs one Newton body for all of them (compile time), and a round's rows that are not
pending are done from its start, so that the Newton loop's compaction moves the pending ones
into a small batch at once.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int, PyTree

from .._compaction import Compaction
from .._iterative import AbstractBatchedIteration, iterate
from .._status import Status
from .._tree import where_batch as _where
from . import _collocation as colloc
from . import _mesh as mesh
from . import _staircase as staircase
from ._linear import AbstractStaircase, default_staircase
from ._newton import ChordNewton, NewtonProblem, NewtonState
from ._problem import AbstractTwoPointBVP
from ._solution import BVPSolution


class RoundState(eqx.Module):
    """A batch of Newton results with their strict assessment, between mesh rounds."""

    newton: NewtonState  # its mesh, args and factorisation included
    status: Int[Array, " B"]
    errors: Float[Array, "B N-1"]  # RMS residual per interval (NaN without the estimate)
    error: Float[Array, " B"]
    newton_res: Float[Array, " B"]
    bc_res: Float[Array, " B"]
    iterations: Int[Array, " B"]  # over all rounds
    jacobians: Int[Array, " B"]
    rounds: Int[Array, " B"]  # rounds solved


class CollocationSolver(AbstractBatchedIteration):
    """Batched Lobatto IIIA collocation with damped chord Newton and static-shape mesh adaptation.

    **Fields:**
    - `tol`: tolerance on the RMS relative residual of the interpolant on every interval (the
      meaning of solve_bvp's and bvp4c's tolerance).
    - `bc_tol`: tolerance on the boundary residuals (default: `tol`).
    - `newton`: the Newton method of every mesh round (`ChordNewton`: its stopping factor,
      chord and line-search constants and budgets).
    - `max_mesh_refinements`: how many times a path whose error estimate is above `tol` is
      re-solved on a mesh of the same size that equidistributes the error.
    - `adapt_initial_mesh`: before Newton, move the nodes to equidistribute the error estimate
      of the initial guess. Worth it for warm starts (a guess near a solution has nearly the
      solution's error profile), so that N nodes go where the error is.
    - `estimate_error`: compute the error estimate after Newton. Without it (for intermediate
      continuation steps, whose solutions are only warm starts) `error` and `rms_residuals` are
      NaN, no path is TOLERANCE_NOT_MET, and SUCCESS means that Newton converged with the
      boundary residuals within `bc_tol`; the program is smaller and each solve cheaper.
    - `linear_solver`: how the staircase systems are factorised and solved on this machine
      (`KernelStaircase`, `LapackStaircase`; None: `default_staircase()`). Execution only:
      the answers agree to rounding.
    - `compaction`: where the Newton loop moves its last running rows into smaller batches
      (an iteration's residuals and bookkeeping cost the whole batch). Execution only.

    The tolerances are arrays in the compiled programs (changing one does not recompile).
    `solve` is the entry point. `init`, `step` and `terminate` are its mesh rounds, a batched
    iteration (`landing_jax._iterative`) whose every step runs `newton`, itself one.
    """

    tol: float = 1e-3
    bc_tol: float | None = None
    newton: ChordNewton = ChordNewton()
    max_mesh_refinements: int = eqx.field(static=True, default=2)
    adapt_initial_mesh: bool = eqx.field(static=True, default=False)
    estimate_error: bool = eqx.field(static=True, default=True)
    linear_solver: AbstractStaircase | None = None
    compaction: Compaction = Compaction((0.25,), 8)

    @property
    def linear(self) -> AbstractStaircase:
        """The staircase solver: `linear_solver`, or this machine's default."""
        return default_staircase() if self.linear_solver is None else self.linear_solver

    def problem(self, bvp: AbstractTwoPointBVP) -> NewtonProblem:
        """What the Newton iterations of a solve of `bvp` are about (`NewtonProblem`)."""
        return NewtonProblem(bvp, self.tol, self.tol if self.bc_tol is None else self.bc_tol, self.linear)

    def _adapt_mesh_to_guess(self, bvp, tau, y, p, args):
        res = ChordNewton.residual(bvp, tau, y, p, args)
        errors = jax.vmap(mesh.rms_residuals, in_axes=(None, 0, 0, 0, 0, 0, 0, 0))(
            bvp, tau, y, p, args, res.f, res.f_mid, res.interior
        )
        new_tau = jax.vmap(mesh.equidistribute)(tau, errors)
        new_y = jax.vmap(lambda t, y, f, s: mesh.hermite_evaluate(t, y, f, s)[0])(tau, y, res.f, new_tau)
        ok = jnp.all(jnp.isfinite(new_y), axis=(1, 2)) & jnp.all(jnp.isfinite(new_tau), axis=1)
        return _where(ok, new_tau, tau), _where(ok, new_y, y)

    # ---- the public entry point -------------------------------------------------------------
    def solve(
        self,
        bvp: AbstractTwoPointBVP,
        tau: Float[Array, "B N"],
        y: Float[Array, "B N n"],
        p: Float[Array, "B n_p"],
        args: PyTree,
        lu: staircase.StaircaseLU | None = None,
        lu_valid: Bool[Array, " B"] | None = None,
        active: Bool[Array, " B"] | None = None,
    ) -> BVPSolution:
        """Solve B BVPs from their initial guesses.

        **Arguments:**
        - `bvp`: the problem, the same for every path.
        - `tau`, `y`, `p`: each path's mesh, and the guesses of the solution on it and of the
          parameters.
        - `args`: per-path data of the problem, leaves with a leading B axis.
        - `lu`: optionally a factorised Newton matrix per path (from a previous solve on the
          same meshes, e.g. the previous homotopy step) to start chord iterations with.
        - `lu_valid`: (B,) which paths' `lu` to trust (default all); the others compute a fresh
          one.
        - `active`: (B,) the paths to solve (default all). The others are returned as given
          (mesh, y, p, `lu`), with status MAX_ITERATIONS, 0 iterations and NaN in `f`, the
          residuals and the error estimate (nothing is evaluated for them), so that dead paths
          of a continuation cost nothing.

        **Returns:**
        A `BVPSolution` with a strict status per path.
        """
        batch = y.shape[0]
        self._check(bvp, tau, y, p)
        if self.adapt_initial_mesh:
            if lu is not None:
                raise ValueError("adapt_initial_mesh moves the mesh, so a given `lu` would not match it")
            tau, y = self._adapt_mesh_to_guess(bvp, tau, y, p, args)
        if lu is None:
            lu = self._blank_lu(bvp, y)
            refresh = jnp.ones(batch, bool)
        else:
            refresh = jnp.zeros(batch, bool) if lu_valid is None else ~lu_valid
        active = jnp.ones(batch, bool) if active is None else active

        c = self.init(bvp, tau, y, p, args, active, lu, refresh)
        # Without refinement rounds one round is all, and no loop is traced for it.
        c = iterate(self, bvp, c) if self.max_mesh_refinements > 0 else self.step(bvp, c)
        sol = c.newton
        return BVPSolution(
            tau=sol.tau,
            y=sol.y,
            p=sol.p,
            f=sol.res.f,
            status=c.status,
            iterations=c.iterations,
            jacobians=c.jacobians,
            mesh_refinements=jnp.maximum(c.rounds - 1, 0),
            error=c.error,
            rms_residuals=c.errors,
            bc_residual=c.bc_res,
            newton_residual=c.newton_res,
            lu=sol.lu,
        )

    def blank_solution(self, bvp: AbstractTwoPointBVP, tau, y, p) -> BVPSolution:
        """Return a placeholder solution: the carry of a homotopy loop before its first step.

        **Arguments:**
        - `bvp`: the problem `solve` would be given.
        - `tau`, `y`, `p`: (B, N), (B, N, n), (B, n_p): the meshes and the guesses to hold.

        **Returns:**
        A `BVPSolution` of the shapes `solve` returns for these arguments, holding (tau, y, p)
        and zeros elsewhere (no valid `lu`). It is built without tracing a solve.
        """
        batch = y.shape[0]
        zeros_i = jnp.zeros(batch, jnp.int32)
        zeros_f = jnp.zeros(batch, y.dtype)
        return BVPSolution(tau=tau, y=y, p=p, f=jnp.zeros_like(y), status=zeros_i, iterations=zeros_i,
                           jacobians=zeros_i, mesh_refinements=zeros_i, error=zeros_f,
                           rms_residuals=jnp.zeros((batch, tau.shape[1] - 1), y.dtype),
                           bc_residual=zeros_f, newton_residual=zeros_f, lu=self._blank_lu(bvp, y))

    def _blank_lu(self, bvp, y) -> staircase.StaircaseLU:
        """Zero factors of the shape a factorisation of the batch's Newton matrices has (a
        placeholder, never used: every row refreshes its Jacobian first). The shapes come from
        the factorisation of blocks of the right shapes alone, so no Jacobian is traced just
        for its shapes."""
        batch, n_nodes, n = y.shape
        m, n_left = n + bvp.n_params, bvp.n_left
        block = lambda *shape: jax.ShapeDtypeStruct((batch,) + shape, y.dtype)
        blocks = colloc.JacobianBlocks(bc_left=block(n_left, m), left=block(n_nodes - 1, m, m),
                                       right=block(n_nodes - 1, m, m), bc_right=block(m - n_left, m))
        shapes = jax.eval_shape(jax.vmap(staircase.factor), blocks)  # the same for every backend
        return jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)

    def _check(self, bvp, tau, y, p):
        """Raise ValueError for inconsistent shapes or options."""
        batch, n_nodes, n = y.shape
        if n != bvp.n_state or p.shape != (batch, bvp.n_params) or tau.shape != (batch, n_nodes):
            raise ValueError(
                f"shape mismatch: tau {tau.shape}, y {y.shape}, p {p.shape} for a BVP with "
                f"n_state={bvp.n_state}, n_params={bvp.n_params}"
            )
        if n_nodes < 3:
            raise ValueError("the mesh needs at least 3 nodes")
        if self.max_mesh_refinements > 0 and not self.estimate_error:
            raise ValueError("mesh refinement needs the error estimate (estimate_error=True)")

    def _assess(self, bvp, state: NewtonState, iterations, jacobians, rounds) -> RoundState:
        """Return the Newton result `state` with its strict per-path status (NONFINITE,
        TOLERANCE_NOT_MET, MAX_ITERATIONS or Newton's), error estimate and residuals, and the
        given counts."""
        tau = state.tau
        newton_res, bc_res, converged, finite = self.newton.converged(self.problem(bvp), tau, state.res)
        finite = finite & jnp.all(jnp.isfinite(state.y), axis=(1, 2))
        if self.estimate_error:
            errors = jax.vmap(mesh.rms_residuals, in_axes=(None, 0, 0, 0, 0, 0, 0, 0))(
                bvp, tau, state.y, state.p, state.args, state.res.f, state.res.f_mid, state.res.interior
            )
            error = jnp.max(errors, axis=-1)
            finite = finite & jnp.isfinite(error)
            too_coarse = error > self.tol
        else:
            errors = jnp.full(tau.shape[:1] + (tau.shape[1] - 1,), jnp.nan, tau.dtype)
            error = errors[:, 0]
            too_coarse = jnp.zeros_like(finite)
        status = jnp.where(converged & ~finite, Status.NONFINITE, state.status)
        status = jnp.where(converged & finite & too_coarse, Status.TOLERANCE_NOT_MET, status)
        status = jnp.where(~converged & (status == Status.SUCCESS), Status.MAX_ITERATIONS, status)
        return RoundState(newton=state, status=status, errors=errors, error=error,
                          newton_res=newton_res, bc_res=bc_res, iterations=iterations,
                          jacobians=jacobians, rounds=rounds)

    # ---- mesh rounds as init / step / terminate ---------------------------------------------
    def init(self, bvp: AbstractTwoPointBVP, tau, y, p, args, active, lu, refresh) -> RoundState:
        """The guesses before round 0: the active paths pending (status TOLERANCE_NOT_MET, round
        0), the others MAX_ITERATIONS with 0 iterations. Nothing is evaluated here: residuals,
        error estimates and f are NaN until a round solves the row (the residual at the guess
        is computed once, by round 0: one traced copy of the RHS less)."""
        batch = y.shape[0]
        dtype = y.dtype
        nan = lambda shape: jnp.full(shape, jnp.nan, dtype)
        res_shape = jax.eval_shape(lambda: ChordNewton.residual(bvp, tau, y, p, args))
        res = jax.tree_util.tree_map(lambda s: jnp.full(s.shape, jnp.nan, s.dtype), res_shape)
        zeros = jnp.zeros(batch, jnp.int32)
        step = jnp.zeros(y.shape[:2] + (bvp.n_state + bvp.n_params,), dtype)
        status = jnp.where(active, Status.TOLERANCE_NOT_MET, Status.MAX_ITERATIONS).astype(jnp.int32)
        state = NewtonState(tau, args, y, p, res, lu, step, jnp.zeros(batch, dtype), refresh, ~active,
                            status, zeros, zeros)
        return RoundState(newton=state, status=status, errors=nan(tau.shape[:1] + (tau.shape[1] - 1,)),
                          error=nan(batch), newton_res=nan(batch), bc_res=nan(batch),
                          iterations=zeros, jacobians=zeros, rounds=zeros)

    def terminate(self, bvp: AbstractTwoPointBVP, c: RoundState) -> Bool[Array, " B"]:
        """Every path is pending in round 0; after it, those whose error estimate is above tol,
        for at most `max_mesh_refinements` more rounds."""
        return ~((c.status == Status.TOLERANCE_NOT_MET) & (c.rounds <= self.max_mesh_refinements))

    def step(self, bvp: AbstractTwoPointBVP, c: RoundState) -> RoundState:
        """One round: Newton on the pending paths, from their guess in round 0 and after that
        on a mesh of the same size that equidistributes their error estimate."""
        pending = ~self.terminate(bvp, c)
        old = c.newton
        tau, y, refresh = old.tau, old.y, old.refresh
        if self.max_mesh_refinements > 0:
            new_tau = jax.vmap(mesh.equidistribute)(old.tau, c.errors)
            new_y = jax.vmap(lambda t, y, f, s: mesh.hermite_evaluate(t, y, f, s)[0])(
                old.tau, old.y, old.res.f, new_tau
            )
            move = pending & (c.rounds > 0)
            tau, y = _where(move, new_tau, tau), _where(move, new_y, y)
            refresh = refresh | move  # a new mesh needs a new Jacobian
        # The residual of every pending row at its guess (round 0) or on its new mesh; the rows
        # that are not pending keep theirs, as a step of the rounds must leave them unchanged.
        res = _where(pending, ChordNewton.residual(bvp, tau, y, old.p, old.args), old.res)
        state = self.newton.run(self.problem(bvp), tau, y, old.p, old.args, pending, old.lu, refresh, res,
                                self.compaction.sizes(y.shape[0]))
        update = self._assess(bvp, state, c.iterations + state.iterations,
                              c.jacobians + state.jacobians, c.rounds + 1)
        # Newton leaves the factors of the rows that are not pending as they were (they are done
        # from its start), so they are taken from `update` as they are: a per-row select of
        # them would cost a pass over megabytes per path.
        without_lu = lambda r: eqx.tree_at(lambda r: r.newton.lu, r, None)
        merged = _where(pending, without_lu(update), without_lu(c))
        return eqx.tree_at(lambda r: r.newton.lu, merged, update.newton.lu, is_leaf=lambda x: x is None)
