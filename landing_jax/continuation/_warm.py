"""Warm marching: continue a solved free-time landing from a nearby state to x0.

Given an extremal of the free-time problem from x_start (for example a solved landing turned
about the vertical so that its initial yaw is x0's), march the free-time problem along
x_s = x_start + s (x0 - x_start) from s = 0 to s = 1. The first trial goes all the way
(s = `first_step`); a converged trial that took few Newton iterations doubles the path's step,
a failed one restores the last converged solution and halves it. A path stops when it reaches
s = 1, or fails when its step falls below `min_step` or it has used `max_trials` trials.

Each trial starts from the tangent (Euler) predictor z + ds dz/ds rather than from z: the
residual G(z, s) depends on s only through the initial condition y_0[:n] = x_s, so
dz/ds = G_z^-1 (x0 - x_start, 0, ..., 0) is one substitution with the factorised Newton matrix
that the last converged solve leaves behind. Newton then starts O(ds^2) from the solution
instead of O(ds). The first trip of the loop solves the given extremal at s = 0 on the solver's
mesh (it was resampled onto it), which also provides that factorisation; a start that does not
polish marches from the given guess itself. Polishing inside the loop, rather than by a solve
before it, keeps one Newton solver in the compiled program instead of two.

Each row may come with several starts (for example its nearest library landings, nearest
first). A row whose march gives up starts again from its next start, inside the same loop:
the retries run in the loop's compacted sub-batches, at the cost of the rows that need them,
and add nothing to the compiled program.

Why the free-time problem and not the fixed-time one of the paper's march: the start is
already an exact free-time extremal, and t_f moves with x0 (it is a smooth function of x0 on
one extremal branch), so no separate t_f guess is needed and every step's solution is a
landing from x_s.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from .._chunked import update_rows
from .._compaction import Compaction
from .._iterative import AbstractBatchedIteration, iterate
from .._status import Status
from .._tree import where_batch as _where
from ..bvp import BVPSolution, CollocationSolver
from ..ocp import LandingArgs, PontryaginBVP
from ._marching import MarchProblem, MarchResult, initial_carry


class WarmState(eqx.Module):
    budget: Int[Array, " B"]  # trials over all starts
    starts_x: Float[Array, "B R n"]
    starts_y: Float[Array, "B R N m"]
    starts_tf: Float[Array, "B R"]
    attempt: Int[Array, " B"]  # which start the row is marching from
    x_start: Float[Array, "B n"]
    x_target: Float[Array, "B n"]
    sol: BVPSolution
    has_lu: Bool[Array, " B"]  # `sol.lu` is a factorisation on `sol`'s mesh
    polishing: Bool[Array, " B"]  # the next trip solves at s = 0
    s: Float[Array, " B"]  # last converged s
    step: Float[Array, " B"]
    running: Bool[Array, " B"]
    reached: Bool[Array, " B"]
    failed_step: Int[Array, " B"]
    failed_status: Int[Array, " B"]
    trials: Int[Array, " B"]  # over all starts
    attempt_trials: Int[Array, " B"]  # from the current start
    iterations: Int[Array, " B"]
    jacobians: Int[Array, " B"]


class WarmMarch(AbstractBatchedIteration):
    """The warm march as a batched iteration, and its step-size control (see the module
    docstring): one `step` is one trial of every running row. `warm_march` runs it."""

    first_step: float = 1.0
    grow: float = 2.0
    shrink: float = 0.5
    min_step: float = 1.0 / 32.0
    fast_iterations: int = 4
    max_trials: int = eqx.field(static=True, default=24)
    # Intermediate solutions are warm starts only: a trial whose Newton iteration converged
    # counts as a success even where the error estimate is above the solver's tolerance (the
    # final solve on the full mesh is checked strictly).
    converged_is_enough: bool = eqx.field(static=True, default=True)
    # The last running rows move to sub-batches of these fractions of the batch (most rows
    # reach x0 in a few trials, a few need many: `compacting_while_loop`).
    compaction: Compaction = Compaction((0.25, 0.0625), 8)

    def full_budget(self, n_starts: int) -> int:
        """The trials a row may use over `n_starts` starts without a `trial_budget`: all of
        every start's."""
        return n_starts * self.max_trials

    def init(self, problem: MarchProblem, x_start, tau, y, tf, x_target, active, trial_budget) -> WarmState:
        """The state before the first trip: each active row polishes its first start at s = 0
        (`warm_march` documents the arguments)."""
        batch, n_starts = x_start.shape[:2]
        dtype = x_start.dtype
        starts_tf = tf.astype(dtype)
        active = jnp.ones(batch, bool) if active is None else active
        budget = jnp.full(batch, self.full_budget(n_starts), jnp.int32) if trial_budget is None else trial_budget
        # The first start as the carry (its placeholder factorisation is never used: `has_lu` is
        # False until the polishing solve).
        start = initial_carry(problem.solver, problem.bvp, tau, y[:, 0], starts_tf[:, :1])
        zeros = jnp.zeros(batch, jnp.int32)
        return WarmState(
            budget=budget,
            starts_x=x_start,
            starts_y=y,
            starts_tf=starts_tf,
            attempt=zeros,
            x_start=x_start[:, 0],
            x_target=x_target,
            sol=start,
            has_lu=jnp.zeros(batch, bool),
            polishing=active,
            s=jnp.zeros(batch, dtype),
            step=jnp.full(batch, self.first_step, dtype),
            running=active,
            reached=jnp.zeros(batch, bool),
            failed_step=zeros - 1,
            failed_status=zeros,
            trials=zeros,
            attempt_trials=zeros,
            iterations=zeros,
            jacobians=zeros,
        )

    def terminate(self, problem: MarchProblem, c: WarmState) -> Bool[Array, " B"]:
        return ~c.running

    def step(self, problem: MarchProblem, c: WarmState) -> WarmState:
        """One trial of every running row: a polishing solve at s = 0, or a step from the last
        converged s, whose size then grows or shrinks; a row that gives up moves on to its next
        start."""
        solver, bvp = problem.solver, problem.bvp
        n_starts = c.starts_x.shape[1]
        # A polishing trip solves at s = 0 itself; the others step on from the last s.
        s_try = jnp.where(c.polishing, c.s, jnp.minimum(1.0, c.s + c.step))
        prev = c.sol
        dx = c.x_target - c.x_start
        x_s = c.x_start + s_try[:, None] * dx
        tangent = lambda lu, dx: _tangent(solver, bvp, lu, dx, prev.tau.shape[1])
        chunk = solver.linear.update_chunk
        if chunk is None:
            dy, dp = jax.vmap(tangent)(prev.lu, dx)
        else:  # the rows that step from a factorisation only
            dy, dp = update_rows(tangent, chunk, c.running & c.has_lu,
                                 (jnp.zeros_like(prev.y), jnp.zeros_like(prev.p)), prev.lu, dx)
        ds = s_try - c.s
        # Without a factorisation (polishing, or a start that did not polish) a trial starts
        # from z itself.
        y_guess = _where(c.has_lu, prev.y + ds[:, None, None] * dy, prev.y)
        p_guess = _where(c.has_lu, prev.p + ds[:, None] * dp, prev.p)
        sol = solver.solve(bvp, prev.tau, y_guess, p_guess, LandingArgs(x_s, p_guess[:, 0]),
                           lu=prev.lu, lu_valid=c.has_lu, active=c.running)
        run = c.running
        polish = run & c.polishing
        run_step = run & ~c.polishing
        ok = run & _accepted(sol, self) & (sol.p[:, 0] > 0)
        step_ok = ok & run_step
        fast = sol.iterations <= self.fast_iterations
        step = jnp.where(step_ok & fast, c.step * self.grow, c.step)
        step = jnp.where(run_step & ~ok, c.step * self.shrink, step)
        trials = c.attempt_trials + run_step
        reached = c.reached | (step_ok & (s_try >= 1.0))
        gave_up = run_step & ~ok & ((step < self.min_step) | (trials >= self.max_trials))
        gave_up = gave_up | (step_ok & ~reached & (trials >= self.max_trials))
        out_of_budget = run_step & ~reached & (c.trials + run_step >= c.budget)
        # A row that gave up starts again from its next start, if it has one and trials left.
        again = gave_up & (c.attempt + 1 < n_starts) & ~out_of_budget
        gave_up = gave_up | out_of_budget
        attempt = jnp.minimum(c.attempt + again, n_starts - 1)
        take = lambda a: jnp.take_along_axis(a, attempt.reshape((-1,) + (1,) * (a.ndim - 1)), axis=1)[:, 0]
        restart = eqx.tree_at(lambda s: (s.y, s.p), prev, (take(c.starts_y), take(c.starts_tf)[:, None]))
        gave_up = gave_up & ~again
        new_sol = _where(ok, sol, prev)
        return WarmState(
            budget=c.budget,
            starts_x=c.starts_x,
            starts_y=c.starts_y,
            starts_tf=c.starts_tf,
            attempt=attempt,
            x_start=_where(again, take(c.starts_x), c.x_start),
            x_target=c.x_target,
            # A start that did not polish keeps the given guess (its trials start from it).
            sol=_where(again, restart, new_sol),
            # A failed trial's factorisation is at a state that was not reached: keep the old.
            has_lu=(c.has_lu | ok) & ~again,
            polishing=(c.polishing & ~polish) | again,
            s=jnp.where(again, 0.0, jnp.where(step_ok, s_try, c.s)),
            step=jnp.where(again, self.first_step, step),
            running=run & ~reached & ~gave_up,
            reached=reached,
            failed_step=jnp.where(gave_up, trials - 1, c.failed_step),
            failed_status=jnp.where(gave_up, sol.status, c.failed_status),
            trials=c.trials + run_step,
            attempt_trials=jnp.where(again, 0, trials),
            iterations=c.iterations + jnp.where(run, sol.iterations, 0),
            jacobians=c.jacobians + jnp.where(run, sol.jacobians, 0),
        )


def warm_march(
    solver: CollocationSolver,
    bvp: PontryaginBVP,
    x_start: Float[Array, "B R n"],
    tau: Float[Array, "B N"],
    y: Float[Array, "B R N m"],
    tf: Float[Array, "B R"],
    x_target: Float[Array, "B n"],
    control: WarmMarch = WarmMarch(),
    active: Bool[Array, " B"] | None = None,
    trial_budget: Int[Array, " B"] | None = None,
) -> MarchResult:
    """March the free-time problem from the extremals (tau, y, tf) at x_start to x_target.

    **Arguments:**
    - `solver`: the collocation solver of each trial (a loose tolerance is enough: the result
      is a warm start for the final solve).
    - `bvp`: the free-time Pontryagin BVP.
    - `x_start`: (B, R, n) initial states of the given extremals: R starts per row, tried in
      order (the next one after a march from the last one gave up).
    - `tau`: (B, N) each row's mesh; `y` (B, R, N, m), `tf` (B, R): the extremals on it, with
      their final times.
    - `x_target`: (B, n) the states to reach.
    - `control`: step-size control.
    - `active`: (B,) rows to march (default all).
    - `trial_budget`: (B,) trials per row over all its starts, after which it gives up (default
      no limit but `control.max_trials` per start). An array, so that one compiled march
      serves different budgets.

    **Returns:**
    A `MarchResult` whose solution is at x_target where `reached`; `steps` counts trials
    over all starts.
    """
    if not bvp.free_time:
        raise ValueError("warm_march continues free-time extremals; pass a free-time BVP")
    problem = MarchProblem(solver, bvp)
    state = control.init(problem, x_start, tau, y, tf, x_target, active, trial_budget)
    sizes = control.compaction.sizes(x_start.shape[0])
    c = iterate(control, problem, state, sizes)
    return MarchResult(c.sol, c.reached, c.failed_step, c.failed_status, c.trials, c.iterations,
                       c.jacobians)


def _tangent(solver: CollocationSolver, bvp: PontryaginBVP, lu, dx, n_nodes: int):
    """Return dz/ds = G_z^-1 (dx, 0, ..., 0) for one row: (dy (N, n), dp (n_p,))."""
    n = bvp.n_state
    zero = jnp.zeros((n_nodes - 1, n + bvp.n_params), dx.dtype)
    dz = solver.linear.solve(lu, dx, zero, jnp.zeros(n + bvp.n_params - bvp.n_left, dx.dtype))
    return dz[:, :n], dz[0, n:]


def _accepted(sol: BVPSolution, control: WarmMarch) -> Bool[Array, " B"]:
    if control.converged_is_enough:
        return sol.success | (sol.status == Status.TOLERANCE_NOT_MET)
    return sol.success
