"""Adaptive space marching: each path's homotopy step grows when Newton converges fast and
shrinks when it fails, with per-path masks in a batched `lax.while_loop`.

The march is geometric in s (x_s = x_T + s (x0 - x_T)): from s, the next trial is
min(1, s * ratio). A converged trial that took few Newton iterations multiplies the path's ratio
by `grow` (capped at `max_ratio`); a failed one restores the last converged solution and takes
the square root of the ratio (halving the step in log s). A path stops when it reaches s = 1,
or fails when its ratio falls below `min_ratio` or it has used `max_trials` trials.

Paths need 7 to 60 trials (median about 17), and a batched trial costs the whole batch, so the
loop moves its last running paths into smaller batches as the others finish
(`compacting_while_loop`, sizes `compaction` times the batch). On the 128 candidate rows of 32
states, where one path ran all 60 trials and 3 ran more than 36, this and the compacted Newton
loop took the march from 141 s to 85 s, with the same paths (experiments/march_compaction.py).
"""

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from .._compaction import compacting_while_loop, compaction_sizes
from .._tree import where_batch as _where
from ..bvp import BVPSolution, CollocationSolver
from ..ocp import LandingArgs, PontryaginBVP
from ._marching import MarchResult, initial_carry, straight_guess


class AdaptiveMarch(eqx.Module):
    """Step-size control of the adaptive march (see the module docstring)."""

    start: float = 1e-3
    initial_ratio: float = 1.3
    grow: float = 1.5
    max_ratio: float = 4.0
    min_ratio: float = 1.01
    fast_iterations: int = 4
    max_trials: int = eqx.field(static=True, default=60)
    # Sub-batch sizes (fractions of the batch) that the last running paths move to; sizes
    # below `min_compacted_batch` rows are not used.
    compaction: tuple[float, ...] = eqx.field(static=True, default=(0.25, 0.0625))
    min_compacted_batch: int = eqx.field(static=True, default=8)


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

    Returns a `MarchResult` (`steps` counts trials, failed ones included; `failed_step` is the
    trial at which a path gave up).
    """
    batch, n = x0.shape
    dtype = x0.dtype
    x_end = bvp.pmp.ocp.terminal_state().astype(dtype)
    tau = jnp.tile(jnp.linspace(0.0, 1.0, n_nodes, dtype=dtype), (batch, 1))
    p = jnp.zeros((batch, 0), dtype)
    active = jnp.ones(batch, bool) if active is None else active

    def args_at(s, x0, tf):
        return LandingArgs(x_end + s[:, None] * (x0 - x_end), tf)

    s_start = jnp.full(batch, control.start, dtype)
    guess = straight_guess(args_at(s_start, x0, tf).x0, x_end, tau[0])
    blank = initial_carry(solver, bvp, tau, guess, p, args_at(s_start, x0, tf))
    zeros = jnp.zeros(batch, jnp.int32)
    state = _AdaptiveState(
        x0=x0,
        tf=tf,
        sol=blank,
        has_solution=jnp.zeros(batch, bool),
        s=jnp.zeros(batch, dtype),
        ratio=jnp.full(batch, control.initial_ratio, dtype),
        running=active,
        reached=jnp.zeros(batch, bool),
        failed_step=zeros - 1,
        failed_status=zeros,
        trials=zeros,
        iterations=zeros,
        jacobians=zeros,
    )

    def body(c: _AdaptiveState) -> _AdaptiveState:
        s_first = jnp.full_like(c.s, control.start)
        s_try = jnp.where(c.has_solution, jnp.minimum(1.0, c.s * c.ratio), s_first)
        prev = c.sol
        no_params = jnp.zeros((s_try.shape[0], 0), dtype)
        sol = solver.solve(bvp, prev.tau, prev.y, no_params, args_at(s_try, c.x0, c.tf),
                           lu=prev.lu, lu_valid=c.has_solution, active=c.running)
        run = c.running
        ok = run & sol.success
        fast = sol.iterations <= control.fast_iterations
        grown = jnp.where(fast, jnp.minimum(c.ratio ** control.grow, control.max_ratio), c.ratio)
        # Step control in log s: ratio^grow after a fast success, sqrt(ratio) after a failure.
        ratio = jnp.where(ok, grown, jnp.where(run, jnp.sqrt(c.ratio), c.ratio))
        if_first = ~c.has_solution & run & ~sol.success
        # A failed very first step shrinks the starting s instead.
        trials = c.trials + run
        reached = c.reached | (ok & (s_try >= 1.0))
        gave_up = run & ~ok & ((ratio < control.min_ratio) | if_first | (trials >= control.max_trials))
        gave_up = gave_up | (run & ok & ~reached & (trials >= control.max_trials))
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

    c = compacting_while_loop(lambda c: c.running, body, state,
                              compaction_sizes(batch, control.compaction, control.min_compacted_batch))
    return MarchResult(c.sol, c.reached, c.failed_step, c.failed_status, c.trials,
                       c.iterations, c.jacobians)
