"""A damped chord Newton method for batches of collocation systems on fixed meshes.

The method is solve_bvp's (Kierzenka & Shampine's affine-invariant damped Newton): the step is
J^-1 r, a trial step of length alpha is accepted when |J^-1 r(z - alpha step)|^2 decreases by
the factor 1 - 2 alpha sigma, and after a full step the same factorised J is kept (chord /
simplified Newton), so most iterations cost one residual and one cheap solve. A new Jacobian is
computed only after a damped step or a slow contraction.

Why the method is batch-aware instead of a vmapped per-path loop: under `vmap` a `lax.cond`
turns into a select that runs both branches, so each iteration would pay for a Jacobian and a
factorisation on every path. Here the decision is taken batch-wide (`jnp.any`), so iterations in
which no path needs a new Jacobian skip it entirely; the per-path work is vmapped. And on a CPU
(`update_chunk`) an iteration computes the Jacobians and factorisations of the rows that ask
for one only, and each line-search trial the substitutions of the rows still searching
(`landing_jax._chunked.update_rows`): in a continuation most rows take chord steps while a few
slow ones ask for a new Jacobian at nearly every iteration, so whole-batch refreshes spent most
of the time on rows that did not need them (docs/history.md, 1.6 "Per-row refreshes").
"""

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import lax
from jaxtyping import Array, Bool, Float, Int, PyTree

from .._chunked import update_rows
from .._iterative import AbstractBatchedIteration, iterate
from .._status import Status
from .._tree import where_batch as _where
from . import _collocation as colloc
from . import _staircase as staircase
from ._linear import AbstractStaircase
from ._problem import AbstractTwoPointBVP


def _sum_squares(z):
    return jnp.sum(z.reshape(z.shape[0], -1) ** 2, axis=-1)


class NewtonState(eqx.Module):
    """A batch of Newton iterates with what the next iteration needs; rows are independent."""

    tau: Float[Array, "B N"]
    args: PyTree  # leaves with the leading B axis
    y: Float[Array, "B N n"]
    p: Float[Array, "B n_p"]
    res: colloc.Residual
    lu: staircase.StaircaseLU  # the chord matrix
    step: Float[Array, "B N m"]  # J^-1 r at (y, p)
    cost: Float[Array, " B"]  # |step|^2
    refresh: Bool[Array, " B"]  # the next iteration factorises a new Jacobian
    done: Bool[Array, " B"]
    status: Int[Array, " B"]
    iterations: Int[Array, " B"]
    jacobians: Int[Array, " B"]


class NewtonProblem(eqx.Module):
    """What every row's Newton iteration is about, the same for all rows (`iterate`'s
    `problem`): the BVP, the tolerances and the linear solver of the collocation solver that
    runs it (`CollocationSolver`, which owns these numbers)."""

    bvp: AbstractTwoPointBVP
    tol: float | Array
    bc_tol: float | Array
    linear: AbstractStaircase


class ChordNewton(AbstractBatchedIteration):
    """Damped chord Newton on a batch of collocation systems (see the module docstring).

    **Fields:**
    - `tol_factor`: Newton stops when the relative midpoint residual is below this times the
      collocation tolerance (solve_bvp uses 0.05), with the boundary residuals below `bc_tol`.
    - `contraction`: the factorised Jacobian is kept while full steps shrink the Newton step by
      at least this factor; otherwise it is recomputed.
    - `sigma`, `backtrack`: a trial step of length alpha is accepted when |J^-1 r|^2 decreases
      by the factor 1 - 2 alpha sigma; otherwise alpha shrinks by `backtrack`, at most
      `line_search_trials` times.
    - `max_iterations`, `max_jacobians`: the budget per solve.
    - `exact_midpoint_jacobian`: evaluate the RHS Jacobian at interval midpoints (else average
      the node Jacobians).
    """

    tol_factor: float = 0.05
    contraction: float = 0.5
    sigma: float = 0.2
    backtrack: float = 0.5
    max_iterations: int = eqx.field(static=True, default=20)
    max_jacobians: int = eqx.field(static=True, default=8)
    line_search_trials: int = eqx.field(static=True, default=4)
    exact_midpoint_jacobian: bool = eqx.field(static=True, default=False)

    # ---- per-path pieces, vmapped over the batch -----------------------------------------
    @staticmethod
    def residual(bvp: AbstractTwoPointBVP, tau, y, p, args) -> colloc.Residual:
        """Return the collocation residuals of the batch."""
        return jax.vmap(colloc.residual, in_axes=(None, 0, 0, 0, 0))(bvp, tau, y, p, args)

    def substitute(self, problem: NewtonProblem, lu, res, rows: Bool[Array, " B"] | None = None,
                   old: Float[Array, "B N m"] | None = None) -> Float[Array, "B N m"]:
        """Return J^-1 r for every row, or with `rows` for those rows (`old` in the others)."""
        one = lambda lu, res: _substitute_row(problem, lu, res)
        if rows is None or problem.linear.update_chunk is None:
            new = jax.vmap(one)(lu, res)
            return new if rows is None else _where(rows, new, old)
        return update_rows(one, problem.linear.update_chunk, rows, old, lu, res)

    def converged(self, problem: NewtonProblem, tau, res):
        """Return (newton_residual, bc_residual, converged, finite), each (B,)."""
        h = jnp.diff(tau)[:, :, None]
        rel_mid = 1.5 * jnp.abs(res.interior) / (h * (1.0 + jnp.abs(res.f_mid)))
        newton_residual = jnp.max(rel_mid.reshape(rel_mid.shape[0], -1), axis=-1)
        bc = jnp.concatenate([res.bc_left, res.bc_right], axis=-1)
        bc_residual = jnp.max(jnp.abs(bc), axis=-1, initial=0.0)
        finite = jnp.isfinite(newton_residual) & jnp.isfinite(bc_residual)
        converged = finite & (newton_residual <= self.tol_factor * problem.tol)
        converged = converged & (bc_residual <= problem.bc_tol)
        return newton_residual, bc_residual, converged, finite

    # ---- init / step / terminate ---------------------------------------------------------
    def init(self, problem: NewtonProblem, tau, y, p, args, active, lu, refresh,
             res: colloc.Residual | None = None) -> NewtonState:
        """Return the state at the guess (y, p): rows not `active`, converged or not finite are
        done; the others take their first step with `lu` where `refresh` is False. `res` is the
        residual at the guess where the caller has it (computed here otherwise)."""
        batch = y.shape[0]
        bvp = problem.bvp
        if res is None:
            res = self.residual(bvp, tau, y, p, args)
        _, _, converged, finite = self.converged(problem, tau, res)
        done = ~active | converged | ~finite
        status = jnp.where(finite, Status.SUCCESS, Status.NONFINITE).astype(jnp.int32)
        step = jnp.zeros(y.shape[:2] + (bvp.n_state + bvp.n_params,), y.dtype)
        reuse = ~done & ~refresh
        step = lax.cond(jnp.any(reuse), lambda: self.substitute(problem, lu, res, reuse, step), lambda: step)
        zeros = jnp.zeros(batch, jnp.int32)
        return NewtonState(tau, args, y, p, res, lu, step, _sum_squares(step), refresh, done, status,
                           zeros, zeros)

    def step(self, problem: NewtonProblem, s: NewtonState) -> NewtonState:
        """One damped Newton iteration of the rows not done, with a new Jacobian where asked."""
        # A lambda, not the bound method: lax.cond hashes its branches, and this method's constants
        # are arrays in a compiled program.
        refresh = lambda p, s: self._refresh_jacobian(p, s)
        s = lax.cond(jnp.any(~s.done & s.refresh), refresh, lambda _, s: s, problem, s)
        alpha, accepted, (y_new, p_new, res_new, step_new, cost_new) = self._line_search(problem, s)
        live = ~s.done
        _, _, converged, finite = self.converged(problem, s.tau, res_new)
        iterations = s.iterations + live
        # Keep the factorised Jacobian after a full step that contracted well (chord Newton);
        # a damped step or a slow contraction asks for a new one.
        contracted = cost_new <= self.contraction**2 * s.cost
        refresh = ~(accepted & (alpha == 1.0) & contracted)
        exhausted = (iterations >= self.max_iterations) | (refresh & (s.jacobians >= self.max_jacobians))
        status = jnp.where(live & ~finite, Status.NONFINITE, s.status)
        status = jnp.where(live & finite & ~converged & exhausted, Status.MAX_ITERATIONS, status)
        changed = (y_new, p_new, res_new, step_new, cost_new, refresh, status, iterations)
        kept = (s.y, s.p, s.res, s.step, s.cost, s.refresh, s.status, s.iterations)
        # A per-path select of what an iteration changes only: the factorisation (changed by
        # `_refresh_jacobian` alone), the mesh and the args are not copied, megabytes per path.
        y, p, res, step, cost, refresh, status, iterations = _where(live, changed, kept)
        return eqx.tree_at(
            lambda t: (t.y, t.p, t.res, t.step, t.cost, t.refresh, t.status, t.iterations, t.done),
            s,
            (y, p, res, step, cost, refresh, status, iterations, s.done | converged | ~finite | exhausted),
        )

    def terminate(self, problem: NewtonProblem, s: NewtonState) -> Bool[Array, " B"]:
        return s.done

    def run(self, problem: NewtonProblem, tau, y, p, args, active, lu, refresh,
            res: colloc.Residual | None = None, sizes: tuple[int, ...] = ()) -> NewtonState:
        """`init`, then `iterate`, the last running rows compacted into batches of `sizes`
        (most rows converge in a few iterations; the last ones should not keep the whole batch
        iterating)."""
        return iterate(self, problem, self.init(problem, tau, y, p, args, active, lu, refresh, res), sizes)

    # ---- the pieces of a step ------------------------------------------------------------
    def _refresh_jacobian(self, problem: NewtonProblem, s: NewtonState) -> NewtonState:
        need = ~s.done & s.refresh
        eps = jnp.finfo(s.y.dtype).eps
        linear = problem.linear

        def one(tau, y, p, args, res):
            lu = linear.factor(problem.bvp, tau, y, p, args, res, self.exact_midpoint_jacobian)
            return lu, _substitute_row(problem, lu, res), ~(lu.min_pivot_ratio() > 10 * eps)

        if linear.update_chunk is None:
            # The whole batch vmapped, the new factors selected row by row inside the vmap, so
            # that they are selected and used while they are in cache (a GPU's parallelism).
            def select(need, old, step, *row):
                new, new_step, singular = one(*row)
                pick = lambda a, b: jnp.where(need, a, b)
                return jax.tree_util.tree_map(pick, new, old), pick(new_step, step), singular

            lu, step, singular = jax.vmap(select)(need, s.lu, s.step, s.tau, s.y, s.p, s.args, s.res)
        else:
            # The rows that ask for a new Jacobian are usually a small part of the batch (a slow
            # row asks again and again while the others take chord steps): on a CPU only they
            # are computed.
            lu, step, singular = update_rows(one, linear.update_chunk, need,
                                             (s.lu, s.step, jnp.zeros_like(need)),
                                             s.tau, s.y, s.p, s.args, s.res)
        singular = need & singular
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

    def _line_search(self, problem: NewtonProblem, s: NewtonState):
        """Backtrack from alpha = 1 until |J^-1 r|^2 has decreased enough (per path)."""
        bvp = problem.bvp
        n = bvp.n_state

        def trial(alpha, rows):
            y_new = s.y - alpha[:, None, None] * s.step[:, :, :n]
            p_new = s.p - alpha[:, None] * s.step[:, 0, n:]
            res_new = self.residual(bvp, s.tau, y_new, p_new, s.args)
            # The substitution for the rows still searching only (the others keep their step).
            step_new = self.substitute(problem, s.lu, res_new, rows, s.step)
            cost_new = _sum_squares(step_new)
            ok = jnp.isfinite(cost_new) & (cost_new < (1.0 - 2.0 * alpha * self.sigma) * s.cost)
            return (y_new, p_new, res_new, step_new, cost_new), ok

        def cond(c):
            _, accepted, k, _ = c
            return (k == 0) | (jnp.any(~accepted) & (k < self.line_search_trials))

        def body(c):
            alpha, accepted, k, best = c
            alpha = jnp.where(accepted | (k == 0), alpha, self.backtrack * alpha)
            pending = ~accepted | (k == 0)
            new, ok = trial(alpha, pending & ~s.done)
            best = _where(pending, new, best)
            return alpha, accepted | (pending & ok), k + 1, best

        placeholder = (s.y, s.p, s.res, s.step, s.cost)
        alpha0 = jnp.ones(s.y.shape[0], s.y.dtype)
        alpha, accepted, _, best = lax.while_loop(cond, body, (alpha0, s.done, 0, placeholder))
        return alpha, accepted, best


def _substitute_row(problem: NewtonProblem, lu, res):
    return problem.linear.solve(lu, *colloc.residual_vector(res, problem.bvp.n_params))
