"""Space marching (the paper's Alg. 3) as one `lax.scan` homotopy over a batch.

Step k solves the fixed-time problem from x_k = x_T + s_k (x0 - x_T), warm-started by step k-1's
solution on its own mesh and with its factorised Newton matrix as the chord matrix: consecutive
problems are close, so most steps need no new Jacobian. A path whose step fails is frozen (not
solved again) and reported with the step at which it failed.

Schedules: the paper's uniform s_k = k / K, and a geometric one from `start` to 1. The
geometric march makes the first states tiny, so that t_f = 24 is not absurdly long for them (a
uniform march often fails at its first step, a state 1-2 m from the origin: far too close for a
24 s landing), and then grows each step by a constant factor.
"""

import equinox as eqx
import jax.numpy as jnp
from jax import lax
from jaxtyping import Array, Bool, Float, Int

from .._tree import where_batch as _where
from ..bvp import BVPSolution, CollocationSolver
from ..ocp import LandingArgs, PontryaginBVP


def uniform_schedule(n_steps: int) -> Float[Array, " K"]:
    """Return s_k = k / K for k = 1..K (the paper's Alg. 3)."""
    return jnp.arange(1, n_steps + 1, dtype=float) / n_steps


def geometric_schedule(n_steps: int, start: float = 1e-3) -> Float[Array, " K"]:
    """Return K values from `start` to 1 with a constant ratio between consecutive ones."""
    return jnp.asarray(start, float) ** (1.0 - jnp.arange(n_steps, dtype=float) / (n_steps - 1))


def straight_guess(x_start: Float[Array, "B n"], x_end: Float[Array, " n"], tau: Float[Array, " N"]):
    """Return y (B, N, 2n): x linear from x_start to x_end, zero costate (the paper's guess)."""
    x = x_start[:, None, :] * (1.0 - tau[None, :, None]) + x_end[None, None, :] * tau[None, :, None]
    return jnp.concatenate([x, jnp.zeros_like(x)], axis=-1)


def initial_carry(solver, bvp, tau, y, p) -> BVPSolution:
    """Return a `BVPSolution` holding the guess (tau, y, p) and zeros elsewhere (no valid `lu`):
    the carry of a homotopy loop before its first step."""
    return solver.blank_solution(bvp, tau, y, p)


class MarchProblem(eqx.Module):
    """What every trial of a march solves: the BVP, with the collocation solver of the trial
    (the `problem` of the marches' `init` / `step` / `terminate`)."""

    solver: CollocationSolver
    bvp: PontryaginBVP


class MarchResult(eqx.Module):
    """The last fixed-time solution of a march, per path, and where the march failed."""

    solution: BVPSolution
    reached: Bool[Array, " B"]  # every step converged
    failed_step: Int[Array, " B"]  # index of the first failed step, -1 if none
    failed_status: Int[Array, " B"]  # the solver's status at that step (SUCCESS if none)
    steps: Int[Array, " B"]  # steps solved (up to and including a failed one)
    iterations: Int[Array, " B"]  # Newton iterations over all steps
    jacobians: Int[Array, " B"]  # Newton matrices factorised over all steps


def space_march(
    solver: CollocationSolver,
    bvp: PontryaginBVP,
    x0: Float[Array, "B n"],
    tf: Float[Array, " B"],
    schedule: Float[Array, " K"],
    n_nodes: int,
    active: Bool[Array, " B"] | None = None,
) -> MarchResult:
    """March the fixed-time problem with final time `tf` from the terminal state to x0.

    Returns a `MarchResult`; `solution` holds, for a path that failed, its last converged step.
    """
    if bvp.free_time:
        raise ValueError("space marching solves fixed-time problems: pass free_time=False")
    batch, n = x0.shape
    x_end = bvp.pmp.ocp.terminal_state().astype(x0.dtype)
    tau = jnp.tile(jnp.linspace(0.0, 1.0, n_nodes, dtype=x0.dtype), (batch, 1))
    p = jnp.zeros((batch, 0), x0.dtype)
    active = jnp.ones(batch, bool) if active is None else active

    def args_at(s):
        return LandingArgs(x_end + s * (x0 - x_end), tf)

    # Step 0 starts from the straight-line guess with no chord matrix; the same scan body
    # serves every step, so the solver is traced once.
    guess = straight_guess(args_at(schedule[0]).x0, x_end, tau[0])
    blank = initial_carry(solver, bvp, tau, guess, p)

    def step(carry, k_and_s):
        k, s = k_and_s
        prev, ok, failed_step, failed_status, steps, iterations, jacobians = carry
        lu_valid = jnp.broadcast_to(k > 0, ok.shape)
        sol = solver.solve(bvp, prev.tau, prev.y, p, args_at(s), lu=prev.lu, lu_valid=lu_valid, active=ok)
        converged = ok & sol.success
        failed_step = jnp.where(ok & ~sol.success, k, failed_step)
        failed_status = jnp.where(ok & ~sol.success, sol.status, failed_status)
        # Keep the last good solution of a failed path (the new one may hold NaN).
        kept = _where(converged, sol, prev)
        return (
            kept,
            converged,
            failed_step,
            failed_status,
            steps + ok,
            iterations + jnp.where(ok, sol.iterations, 0),
            jacobians + jnp.where(ok, sol.jacobians, 0),
        ), None

    zeros = jnp.zeros(batch, jnp.int32)
    init = (blank, active, zeros - 1, zeros, zeros, zeros, zeros)
    ks = jnp.arange(schedule.shape[0], dtype=jnp.int32)
    (last, reached, failed_step, failed_status, steps, iterations, jacobians), _ = lax.scan(
        step, init, (ks, schedule)
    )
    return MarchResult(last, reached, failed_step, failed_status, steps, iterations, jacobians)

