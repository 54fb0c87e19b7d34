"""A damped chord Newton solver for batches of collocation systems.

The method is solve_bvp's (Kierzenka & Shampine's affine-invariant damped Newton): the step is
J^-1 r, a trial step of length alpha is accepted when |J^-1 r(z - alpha step)|^2 decreases by
the factor 1 - 2 alpha sigma, and after a full step the same factorised J is kept (chord /
simplified Newton), so most iterations cost one residual and one cheap solve. A new Jacobian is
computed only after a damped step.

Why the driver is batch-aware instead of a vmapped per-path loop: under `vmap` a `lax.cond`
turns into a select that runs both branches, so each iteration would pay for a Jacobian and a
factorisation on every path. Here the decision is taken batch-wide (`jnp.any`), so iterations in
which no path needs a new Jacobian skip it entirely; the per-path work is vmapped.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import lax
from jaxtyping import Array, Bool, Float, PyTree

from .._compaction import compacting_while_loop, compaction_sizes
from .._status import Status
from .._tree import where_batch as _where
from . import _collocation as colloc
from . import _mesh as mesh
from . import _staircase as staircase
from ._problem import AbstractTwoPointBVP
from ._solution import BVPSolution


def _sum_squares(z):
    return jnp.sum(z.reshape(z.shape[0], -1) ** 2, axis=-1)


class _NewtonState(eqx.Module):
    y: Array
    p: Array
    res: colloc.Residual
    lu: staircase.StaircaseLU
    step: Array
    cost: Array
    refresh: Array
    done: Array
    status: Array
    iterations: Array
    jacobians: Array


class _RefineState(eqx.Module):
    """A batch of solutions with their assessment, between mesh refinement rounds."""

    tau: Array
    state: _NewtonState
    status: Array
    errors: Array
    error: Array
    newton_res: Array
    bc_res: Array
    iterations: Array
    jacobians: Array
    rounds: Array


class CollocationSolver(eqx.Module):
    """Batched Lobatto IIIA collocation with damped chord Newton and static-shape mesh adaptation.

    **Arguments:**
    - `tol`: tolerance on the RMS relative residual of the interpolant on every interval (the
      meaning of solve_bvp's and bvp4c's tolerance).
    - `bc_tol`: tolerance on the boundary residuals (default: `tol`).
    - `max_iterations`, `max_jacobians`: Newton budget per mesh.
    - `max_mesh_refinements`: how many times a path whose error estimate is above `tol` is
      re-solved on a mesh of the same size that equidistributes the error.
    - `exact_midpoint_jacobian`: evaluate the RHS Jacobian at interval midpoints (else average).
    - `adapt_initial_mesh`: before Newton, move the nodes to equidistribute the error estimate
      of the initial guess. Worth it for warm starts (a guess near a solution has nearly the
      solution's error profile), so that N nodes go where the error is.
    - `newton_tol_factor`: Newton stops when the relative midpoint residual is below this times
      `tol` (solve_bvp uses 0.05).
    - `chord_contraction`: the factorised Jacobian is kept while full steps shrink the Newton
      step by at least this factor; otherwise it is recomputed.
    - `estimate_error`: compute the error estimate after Newton. Without it (for intermediate
      continuation steps, whose solutions are only warm starts) `error` and `rms_residuals` are
      NaN, no path is TOLERANCE_NOT_MET, and SUCCESS means that Newton converged with the
      boundary residuals within `bc_tol`; the program is smaller and each solve cheaper.
    - `compaction`, `min_compacted_batch`: once no more than these fractions of the batch are
      still iterating, the Newton loop goes on with them alone in a batch of that size (sizes
      below `min_compacted_batch` are not used): an iteration costs the whole batch, and a
      Jacobian refresh that one slow path asks for would otherwise be paid by every path.
    - `chunked_lapack`: run the batched LAPACK calls of the factorisations and solves in
      sub-batches of a few matrices (`landing_jax.bvp._lapack`), as two or more host devices
      need: whole-batch calls there can deadlock XLA's CPU backend.
    """

    tol: float = 1e-3
    bc_tol: float | None = None
    max_iterations: int = eqx.field(static=True, default=20)
    max_jacobians: int = eqx.field(static=True, default=8)
    max_mesh_refinements: int = eqx.field(static=True, default=2)
    line_search_trials: int = eqx.field(static=True, default=4)
    exact_midpoint_jacobian: bool = eqx.field(static=True, default=False)
    adapt_initial_mesh: bool = eqx.field(static=True, default=False)
    newton_tol_factor: float = 0.05
    chord_contraction: float = 0.5
    sigma: float = 0.2
    backtrack: float = 0.5
    estimate_error: bool = eqx.field(static=True, default=True)
    compaction: tuple[float, ...] = eqx.field(static=True, default=(0.25,))
    min_compacted_batch: int = eqx.field(static=True, default=8)
    chunked_lapack: bool = eqx.field(static=True, default=False)

    # ---- per-path pieces, vmapped over the batch -----------------------------------------
    def _residual(self, bvp, tau, y, p, args):
        return jax.vmap(colloc.residual, in_axes=(None, 0, 0, 0, 0))(bvp, tau, y, p, args)

    def _factor(self, bvp, tau, y, p, args, res):
        def one(tau, y, p, args, res):
            blocks = colloc.jacobian(bvp, tau, y, p, args, res, self.exact_midpoint_jacobian)
            return staircase.factor(blocks, self.chunked_lapack)

        return jax.vmap(one)(tau, y, p, args, res)

    def _solve(self, bvp, lu, res):
        def one(lu, res):
            return staircase.solve(lu, *colloc.residual_vector(res, bvp.n_params), chunked=self.chunked_lapack)

        return jax.vmap(one)(lu, res)

    def _converged(self, bvp, tau, res):
        """Return (newton_residual, bc_residual, converged, finite), each (B,)."""
        h = jnp.diff(tau)[:, :, None]
        rel_mid = 1.5 * jnp.abs(res.interior) / (h * (1.0 + jnp.abs(res.f_mid)))
        newton_residual = jnp.max(rel_mid.reshape(rel_mid.shape[0], -1), axis=-1)
        bc = jnp.concatenate([res.bc_left, res.bc_right], axis=-1)
        bc_residual = jnp.max(jnp.abs(bc), axis=-1, initial=0.0)
        bc_tol = self.tol if self.bc_tol is None else self.bc_tol
        finite = jnp.isfinite(newton_residual) & jnp.isfinite(bc_residual)
        converged = finite & (newton_residual <= self.newton_tol_factor * self.tol)
        converged = converged & (bc_residual <= bc_tol)
        return newton_residual, bc_residual, converged, finite

    # ---- damped chord Newton on a fixed mesh ----------------------------------------------
    def _newton(self, bvp, tau, y, p, args, active, lu, refresh) -> _NewtonState:
        n = bvp.n_state
        batch = y.shape[0]
        res = self._residual(bvp, tau, y, p, args)
        _, _, converged, finite = self._converged(bvp, tau, res)
        done = ~active | converged | ~finite
        status = jnp.where(finite, Status.SUCCESS, Status.NONFINITE).astype(jnp.int32)
        step = jnp.zeros(y.shape[:2] + (n + bvp.n_params,), y.dtype)
        reuse = ~done & ~refresh
        step = lax.cond(
            jnp.any(reuse),
            lambda: _where(reuse, self._solve(bvp, lu, res), step),
            lambda: step,
        )
        zeros = jnp.zeros(batch, jnp.int32)
        state = _NewtonState(y, p, res, lu, step, _sum_squares(step), refresh, done, status, zeros, zeros)
        eps = jnp.finfo(y.dtype).eps

        def refresh_jacobian(s: _NewtonState, tau, args) -> _NewtonState:
            need = ~s.done & s.refresh
            new_lu = self._factor(bvp, tau, s.y, s.p, args, s.res)
            ratio = jax.vmap(lambda lu: lu.min_pivot_ratio())(new_lu)
            singular = need & ~(ratio > 10 * eps)
            lu = _where(need, new_lu, s.lu)
            step = _where(need, self._solve(bvp, lu, s.res), s.step)
            return eqx.tree_at(
                lambda s: (s.lu, s.step, s.cost, s.jacobians, s.done, s.status),
                s,
                (
                    lu,
                    step,
                    jnp.where(need, _sum_squares(step), s.cost),
                    s.jacobians + need,
                    s.done | singular,
                    jnp.where(singular, Status.SINGULAR_JACOBIAN, s.status),
                ),
            )

        def line_search(s: _NewtonState, tau, args):
            """Backtrack from alpha = 1 until |J^-1 r|^2 has decreased enough (per path)."""

            def trial(alpha):
                y_new = s.y - alpha[:, None, None] * s.step[:, :, :n]
                p_new = s.p - alpha[:, None] * s.step[:, 0, n:]
                res_new = self._residual(bvp, tau, y_new, p_new, args)
                step_new = self._solve(bvp, s.lu, res_new)
                cost_new = _sum_squares(step_new)
                ok = jnp.isfinite(cost_new) & (cost_new < (1.0 - 2.0 * alpha * self.sigma) * s.cost)
                return (y_new, p_new, res_new, step_new, cost_new), ok

            def cond(c):
                _, accepted, k, _ = c
                return (k == 0) | (jnp.any(~accepted) & (k < self.line_search_trials))

            def body(c):
                alpha, accepted, k, best = c
                alpha = jnp.where(accepted | (k == 0), alpha, self.backtrack * alpha)
                new, ok = trial(alpha)
                pending = ~accepted | (k == 0)
                best = _where(pending, new, best)
                return alpha, accepted | (pending & ok), k + 1, best

            placeholder = (s.y, s.p, s.res, s.step, s.cost)
            alpha0 = jnp.ones(s.y.shape[0], s.y.dtype)
            alpha, accepted, _, best = lax.while_loop(cond, body, (alpha0, s.done, 0, placeholder))
            return alpha, accepted, best

        def iterate(carry):
            s, tau, args = carry
            s = lax.cond(jnp.any(~s.done & s.refresh), refresh_jacobian, lambda s, *_: s, s, tau, args)
            alpha, accepted, (y_new, p_new, res_new, step_new, cost_new) = line_search(s, tau, args)
            live = ~s.done
            _, _, converged, finite = self._converged(bvp, tau, res_new)
            iterations = s.iterations + live
            # Keep the factorised Jacobian after a full step that contracted well (chord Newton);
            # a damped step or a slow contraction asks for a new one.
            contracted = cost_new <= self.chord_contraction**2 * s.cost
            refresh = ~(accepted & (alpha == 1.0) & contracted)
            exhausted = (iterations >= self.max_iterations) | (refresh & (s.jacobians >= self.max_jacobians))
            status = jnp.where(live & ~finite, Status.NONFINITE, s.status)
            status = jnp.where(live & finite & ~converged & exhausted, Status.MAX_ITERATIONS, status)
            new = _NewtonState(
                y=y_new,
                p=p_new,
                res=res_new,
                lu=s.lu,
                step=step_new,
                cost=cost_new,
                refresh=refresh,
                done=s.done,
                status=status,
                iterations=iterations,
                jacobians=s.jacobians,
            )
            # Per-path select of everything but the factorisation, which only `refresh_jacobian`
            # changes (selecting it here would copy megabytes per path and iteration).
            new = eqx.tree_at(lambda t: t.lu, _where(live, eqx.tree_at(lambda t: t.lu, new, None), 
                              eqx.tree_at(lambda t: t.lu, s, None)), s.lu, is_leaf=lambda x: x is None)
            new = eqx.tree_at(lambda s: s.done, new, s.done | converged | ~finite | exhausted)
            return new, tau, args

        # Most paths converge in a few iterations; the last ones move to a smaller batch so that
        # they do not keep the whole batch iterating (tau and args travel with their rows).
        sizes = compaction_sizes(batch, self.compaction, self.min_compacted_batch)
        state, _, _ = compacting_while_loop(lambda c: ~c[0].done, iterate, (state, tau, args), sizes)
        return state

    def _adapt_mesh_to_guess(self, bvp, tau, y, p, args):
        res = self._residual(bvp, tau, y, p, args)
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
        """Solve B BVPs from the initial guesses (tau, y, p); `args` leaves have a leading B axis.

        `lu` optionally gives a factorised Newton matrix per path (from a previous solve on the
        same meshes, e.g. the previous homotopy step) to start chord iterations with; `lu_valid`
        (default all True) says which paths' `lu` to trust, the others compute a fresh one.
        Paths with `active` False are not solved (returned as given, status MAX_ITERATIONS with
        0 iterations), so that dead paths of a continuation cost nothing.
        Returns a `BVPSolution` with a status per path.
        """
        batch = y.shape[0]
        self._check(bvp, tau, y, p)
        if self.adapt_initial_mesh:
            if lu is not None:
                raise ValueError("adapt_initial_mesh moves the mesh, so a given `lu` would not match it")
            tau, y = self._adapt_mesh_to_guess(bvp, tau, y, p, args)
        if lu is None:
            shapes = jax.eval_shape(
                lambda: self._factor(bvp, tau, y, p, args, self._residual(bvp, tau, y, p, args))
            )
            lu = jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)
            refresh = jnp.ones(batch, bool)
        else:
            refresh = jnp.zeros(batch, bool) if lu_valid is None else ~lu_valid
        active = jnp.ones(batch, bool) if active is None else active

        # One loop over rounds, so that one Newton body serves them all (compile time): round 0
        # solves every active path on its given mesh, later rounds re-solve the paths whose
        # error is above tol on meshes that equidistribute it. A round's other rows are done
        # from its start, so the Newton loop's compaction moves the pending ones into a small
        # batch at once.
        c = self._unsolved(bvp, tau, y, p, args, active, lu, refresh)
        if self.max_mesh_refinements > 0:
            c = lax.while_loop(lambda c: jnp.any(self._pending(c)), lambda c: self._round(bvp, args, c), c)
        else:
            c = self._round(bvp, args, c)
        return BVPSolution(
            tau=c.tau,
            y=c.state.y,
            p=c.state.p,
            f=c.state.res.f,
            status=c.status,
            iterations=c.iterations,
            jacobians=c.jacobians,
            mesh_refinements=jnp.maximum(c.rounds - 1, 0),
            error=c.error,
            rms_residuals=c.errors,
            bc_residual=c.bc_res,
            newton_residual=c.newton_res,
            lu=c.state.lu,
        )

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

    def _assess(self, bvp, tau, state, args, iterations, jacobians, rounds) -> _RefineState:
        """Return the Newton result `state` on mesh `tau` with its strict per-path status
        (NONFINITE, TOLERANCE_NOT_MET, MAX_ITERATIONS or Newton's), error estimate and residuals,
        and the given counts."""
        newton_res, bc_res, converged, finite = self._converged(bvp, tau, state.res)
        finite = finite & jnp.all(jnp.isfinite(state.y), axis=(1, 2))
        if self.estimate_error:
            errors = jax.vmap(mesh.rms_residuals, in_axes=(None, 0, 0, 0, 0, 0, 0, 0))(
                bvp, tau, state.y, state.p, args, state.res.f, state.res.f_mid, state.res.interior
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
        return _RefineState(tau=tau, state=state, status=status, errors=errors, error=error,
                            newton_res=newton_res, bc_res=bc_res, iterations=iterations,
                            jacobians=jacobians, rounds=rounds)

    def _unsolved(self, bvp, tau, y, p, args, active, lu, refresh) -> _RefineState:
        """The guesses as a `_RefineState` before round 0: the active paths pending (status
        TOLERANCE_NOT_MET, round 0), the others MAX_ITERATIONS with 0 iterations."""
        batch = y.shape[0]
        res = self._residual(bvp, tau, y, p, args)
        zeros = jnp.zeros(batch, jnp.int32)
        step = jnp.zeros(y.shape[:2] + (bvp.n_state + bvp.n_params,), y.dtype)
        status = jnp.where(active, Status.TOLERANCE_NOT_MET, Status.MAX_ITERATIONS).astype(jnp.int32)
        state = _NewtonState(y, p, res, lu, step, jnp.zeros(batch, y.dtype), refresh, ~active,
                             status, zeros, zeros)
        c = self._assess(bvp, tau, state, args, zeros, zeros, zeros)
        return eqx.tree_at(lambda c: c.status, c, status)

    def _pending(self, c: _RefineState):
        """The paths that the next round solves: every active one in round 0, then those whose
        error estimate is above tol, for at most `max_mesh_refinements` more rounds."""
        return (c.status == Status.TOLERANCE_NOT_MET) & (c.rounds <= self.max_mesh_refinements)

    def _round(self, bvp, args, c: _RefineState) -> _RefineState:
        """One round: Newton on the pending paths, from their guess in round 0 and after that
        on a mesh of the same size that equidistributes their error estimate."""
        pending = self._pending(c)
        old = c.state
        tau, y, refresh = c.tau, old.y, old.refresh
        if self.max_mesh_refinements > 0:
            new_tau = jax.vmap(mesh.equidistribute)(c.tau, c.errors)
            new_y = jax.vmap(lambda t, y, f, s: mesh.hermite_evaluate(t, y, f, s)[0])(
                c.tau, old.y, old.res.f, new_tau
            )
            move = pending & (c.rounds > 0)
            tau, y = _where(move, new_tau, tau), _where(move, new_y, y)
            refresh = refresh | move  # a new mesh needs a new Jacobian
        state = self._newton(bvp, tau, y, old.p, args, pending, old.lu, refresh)
        update = self._assess(bvp, tau, state, args, c.iterations + state.iterations,
                              c.jacobians + state.jacobians, c.rounds + 1)
        return _where(pending, update, c)
