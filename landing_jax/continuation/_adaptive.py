"""Adaptive space marching: each path's homotopy step grows when Newton converges fast and
shrinks when it fails, with per-path masks in a batched `lax.while_loop`.

The march is geometric in s (x_s = x_T + s (x0 - x_T)): from s, the next trial is
min(1, s * ratio). A converged trial that took few Newton iterations multiplies the path's ratio
by `grow` (capped at `max_ratio`); a failed one restores the last converged solution and takes
the square root of the ratio (halving the step in log s). A path stops when it reaches s = 1,
or fails when its ratio falls below `min_ratio` or it has used `max_trials` trials.

Paths need 7 to 60 trials (median about 17), and a batched trial costs the whole batch, so the
loop moves its last running paths into smaller batches as the others finish
(`iterate`, sizes `compaction` times the batch; experiments/march_compaction.py measures what
that buys).
"""

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from .._compaction import Compaction
from .._iterative import AbstractBatchedIteration, iterate
from .._tree import where_batch as _where
from ..bvp import BVPSolution, CollocationSolver
from ..ocp import LandingArgs, PontryaginBVP
from ._marching import MarchProblem, MarchResult, initial_carry, straight_guess


class _AdaptiveState(eqx.Module):
    """Everything per path (x0 and tf included), so that the loop can move rows into smaller
    batches."""

    x0: Float[Array, "B n"]
    tf: Float[Array, " B"]
    sol: BVPSolution
    has_solution: Bool[Array, " B"]  # a converged step exists (its lu is valid)
    s: Float[Array, " B"]  # last converged s (0: none yet)
    ratio: Float[Array, " B"]
    running: Bool[Array, " B"]
    reached: Bool[Array, " B"]
    failed_step: Int[Array, " B"]
    failed_status: Int[Array, " B"]
    trials: Int[Array, " B"]
    iterations: Int[Array, " B"]
    jacobians: Int[Array, " B"]


class AdaptiveMarch(AbstractBatchedIteration):
    """The adaptive march as a batched iteration, and its step-size control (see the module
    docstring): one `step` is one trial of every running row. `adaptive_march` runs it."""

    start: float = 1e-3
    initial_ratio: float = 1.3
    grow: float = 1.5
    max_ratio: float = 4.0
    min_ratio: float = 1.01
    fast_iterations: int = 4
    max_trials: int = eqx.field(static=True, default=60)
    # Where the last running paths move to smaller batches (`Compaction`).
    compaction: Compaction = Compaction((0.25, 0.0625), 8)

    def init(self, problem: MarchProblem, x0, tf, n_nodes: int, active) -> _AdaptiveState:
        """The state before the first trial, whose guess is the paper's straight line."""
        batch = x0.shape[0]
        dtype = x0.dtype
        tau = jnp.tile(jnp.linspace(0.0, 1.0, n_nodes, dtype=dtype), (batch, 1))
        p = jnp.zeros((batch, 0), dtype)
        active = jnp.ones(batch, bool) if active is None else active
        s_start = jnp.full(batch, self.start, dtype)
        args = _args_at(problem.bvp, s_start, x0, tf)
        guess = straight_guess(args.x0, _terminal_state(problem.bvp, dtype), tau[0])
        blank = initial_carry(problem.solver, problem.bvp, tau, guess, p)
        zeros = jnp.zeros(batch, jnp.int32)
        return _AdaptiveState(
            x0=x0,
            tf=tf,
            sol=blank,
            has_solution=jnp.zeros(batch, bool),
            s=jnp.zeros(batch, dtype),
            ratio=jnp.full(batch, self.initial_ratio, dtype),
            running=active,
            reached=jnp.zeros(batch, bool),
            failed_step=zeros - 1,
            failed_status=zeros,
            trials=zeros,
            iterations=zeros,
            jacobians=zeros,
        )

    def terminate(self, problem: MarchProblem, c: _AdaptiveState) -> Bool[Array, " B"]:
        return ~c.running

    def step(self, problem: MarchProblem, c: _AdaptiveState) -> _AdaptiveState:
        """One trial of every running row, at s * ratio from its last converged s."""
        s_first = jnp.full_like(c.s, self.start)
        s_try = jnp.where(c.has_solution, jnp.minimum(1.0, c.s * c.ratio), s_first)
        prev = c.sol
        no_params = jnp.zeros((s_try.shape[0], 0), c.s.dtype)
        sol = problem.solver.solve(problem.bvp, prev.tau, prev.y, no_params,
                                   _args_at(problem.bvp, s_try, c.x0, c.tf),
                                   lu=prev.lu, lu_valid=c.has_solution, active=c.running)
        run = c.running
        ok = run & sol.success
        fast = sol.iterations <= self.fast_iterations
        grown = jnp.where(fast, jnp.minimum(c.ratio ** self.grow, self.max_ratio), c.ratio)
        # Step control in log s: ratio^grow after a fast success, sqrt(ratio) after a failure.
        ratio = jnp.where(ok, grown, jnp.where(run, jnp.sqrt(c.ratio), c.ratio))
        if_first = ~c.has_solution & run & ~sol.success
        # A failed very first step shrinks the starting s instead.
        trials = c.trials + run
        reached = c.reached | (ok & (s_try >= 1.0))
        gave_up = run & ~ok & ((ratio < self.min_ratio) | if_first | (trials >= self.max_trials))
        gave_up = gave_up | (run & ok & ~reached & (trials >= self.max_trials))
        return _AdaptiveState(
            x0=c.x0,
            tf=c.tf,
            sol=_where(ok, sol, prev),
            has_solution=c.has_solution | ok,
            s=jnp.where(ok, s_try, c.s),
            ratio=ratio,
            running=run & ~reached & ~gave_up,
            reached=reached,
            failed_step=jnp.where(gave_up, trials - 1, c.failed_step),
            failed_status=jnp.where(gave_up, sol.status, c.failed_status),
            trials=trials,
            iterations=c.iterations + jnp.where(run, sol.iterations, 0),
            jacobians=c.jacobians + jnp.where(run, sol.jacobians, 0),
        )


def _terminal_state(bvp: PontryaginBVP, dtype):
    return bvp.pmp.ocp.terminal_state().astype(dtype)


def _args_at(bvp: PontryaginBVP, s, x0, tf) -> LandingArgs:
    x_end = _terminal_state(bvp, x0.dtype)
    return LandingArgs(x_end + s[:, None] * (x0 - x_end), tf)


def adaptive_march(
    solver: CollocationSolver,
    bvp: PontryaginBVP,
    x0: Float[Array, "B n"],
    tf: Float[Array, " B"],
    n_nodes: int,
    control: AdaptiveMarch = AdaptiveMarch(),
    active=None,
) -> MarchResult:
    """March the fixed-time problem from the terminal state to x0 with per-path adaptive steps.

    **Arguments:**
    - `solver`: the collocation solver of each trial.
    - `bvp`: the fixed-time Pontryagin BVP.
    - `x0`: (B, n) the initial states to reach; `tf`: (B,) their final times.
    - `n_nodes`: the uniform mesh of every trial.
    - `control`: step-size control.
    - `active`: (B,) rows to march (default all).

    **Returns:**
    A `MarchResult` (`steps` counts trials, failed ones included; `failed_step` is the trial at
    which a path gave up).
    """
    problem = MarchProblem(solver, bvp)
    state = control.init(problem, x0, tf, n_nodes, active)
    sizes = control.compaction.sizes(x0.shape[0])
    c = iterate(control, problem, state, sizes)
    return MarchResult(c.sol, c.reached, c.failed_step, c.failed_status, c.trials,
                       c.iterations, c.jacobians)
