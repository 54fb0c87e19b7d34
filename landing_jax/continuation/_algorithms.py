"""The paper's Algorithms 1-3 as batched, jit-compiled functions (for reproducing its Table 1,
Fig. 2 and Fig. 3).

- `algorithm_1`: the free-time BVP from a trivial guess and a constant t_f guess.
- `algorithm_2`: the fixed-time BVP at t_f = t_f guess from the same trivial guess, then the
  free-time BVP warm-started by its solution.
- `algorithm_3`: space marching of the fixed-time BVP (`space_march`), then the free-time BVP.

The trivial guess. The paper's Alg. 1 sets x(t) = lambda(t) = 0 on the whole path. By default
(`guess="straight"`) these functions use `straight_guess` instead: x linear from x0 at tau = 0
to the terminal state (the origin) at tau = 1, zero costate, on a uniform mesh, which satisfies
x(0) = x0. `guess="zero"` gives the paper's literal all-zero path. Both end at the origin with
zero costate, an equilibrium of the state-costate system (u* is the hover control there, so
x' = 0; the running cost does not depend on x, so lambda' = -lambda^T f_x = 0): with the
free-time condition written H(1) = 0 ("hamiltonian") the Newton matrix there has a zero row, so
Alg. 1 fails with SINGULAR_JACOBIAN on every state; the paper's time-scaled t_f H(1) = 0
("scaled_hamiltonian", the default here) does not have that zero row.

Strict success: a free-time path succeeds only when the solver reports SUCCESS (Newton
converged, collocation error and boundary residuals within tolerance, finite values) *and*
t_f > 0; a converged t_f <= 0 (or NaN) is reported as NEGATIVE_FINAL_TIME. In Alg. 2 and 3 a
path whose fixed-time warm start failed is not solved in free time and reports
CONTINUATION_FAILED.

`tf_guess` is a per-path array, so sweeping the t_f guess (or stacking several guesses into one
batch) does not recompile; `n_nodes`, `n_steps`, `schedule`, `guess` and
`free_time_condition` are static.
"""

from typing import Literal

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from .._status import Status
from ..bvp import BVPSolution, CollocationSolver
from ..ocp import AbstractOptimalControlProblem, LandingArgs, PontryaginBVP
from ._marching import (
    MarchResult,
    geometric_schedule,
    space_march,
    straight_guess,
    uniform_schedule,
)

Guess = Literal["straight", "zero"]


def _trivial_guess(model, x0, n_nodes: int, guess: Guess):
    """Return (tau (B, N), y (B, N, 2n)): the uniform mesh and the trivial initial path."""
    batch = x0.shape[0]
    tau = jnp.linspace(0.0, 1.0, n_nodes, dtype=x0.dtype)
    if guess == "straight":
        y = straight_guess(x0, model.terminal_state().astype(x0.dtype), tau)
    elif guess == "zero":
        y = jnp.zeros((batch, n_nodes, 2 * x0.shape[1]), x0.dtype)
    else:
        raise ValueError(f"unknown guess {guess!r}: use 'straight' or 'zero'")
    return jnp.tile(tau, (batch, 1)), y


def require_positive_final_time(sol: BVPSolution) -> BVPSolution:
    """Mark converged free-time solutions with t_f <= 0 (or non-finite) as NEGATIVE_FINAL_TIME."""
    tf = sol.p[:, 0]
    status = jnp.where(sol.success & ~(tf > 0), Status.NEGATIVE_FINAL_TIME, sol.status)
    return eqx.tree_at(lambda s: s.status, sol, status.astype(sol.status.dtype))


def _check(x0, tf_guess):
    if x0.ndim != 2:
        raise ValueError(f"x0 must have shape (B, n), got {x0.shape}")
    if tf_guess.shape != x0.shape[:1]:
        raise ValueError(f"tf_guess must have shape (B,) = {x0.shape[:1]}, got {tf_guess.shape}")


def _free_solve(solver, model, condition, tau, y, x0, tf_guess, active) -> BVPSolution:
    free = PontryaginBVP(model, free_time=True, free_time_condition=condition)
    args = LandingArgs(x0, tf_guess)
    sol = solver.solve(free, tau, y, tf_guess[:, None], args, active=active)
    return require_positive_final_time(sol)


@eqx.filter_jit
def algorithm_1(
    solver: CollocationSolver,
    model: AbstractOptimalControlProblem,
    x0: Float[Array, "B n"],
    tf_guess: Float[Array, " B"],
    n_nodes: int,
    free_time_condition: str = "scaled_hamiltonian",
    guess: Guess = "straight",
    active: Bool[Array, " B"] | None = None,
) -> BVPSolution:
    """The paper's Alg. 1: solve the free-time BVP from the trivial path (see the module
    docstring: by default `straight_guess`, x linear from x0 to the origin with zero costate, on
    a uniform mesh of `n_nodes`) and t_f = `tf_guess` (B,).

    Returns the solver's `BVPSolution`, with strict success (t_f <= 0 is NEGATIVE_FINAL_TIME).
    Paths with `active` False are not solved.
    """
    _check(x0, tf_guess)
    tf_guess = tf_guess.astype(x0.dtype)
    tau, y = _trivial_guess(model, x0, n_nodes, guess)
    return _free_solve(solver, model, free_time_condition, tau, y, x0, tf_guess, active)


@eqx.filter_jit
def algorithm_2(
    solver: CollocationSolver,
    model: AbstractOptimalControlProblem,
    x0: Float[Array, "B n"],
    tf_guess: Float[Array, " B"],
    n_nodes: int,
    free_time_condition: str = "scaled_hamiltonian",
    guess: Guess = "straight",
    active: Bool[Array, " B"] | None = None,
) -> tuple[BVPSolution, BVPSolution]:
    """The paper's Alg. 2: solve the fixed-time BVP with t_f = `tf_guess` from the trivial path
    (as in `algorithm_1`), then the free-time BVP from its solution (path, mesh and t_f guess).

    Returns (fixed_solution, free_solution). The free-time solve runs only on the paths whose
    fixed-time solve succeeded; the others report CONTINUATION_FAILED in `free_solution`.
    """
    _check(x0, tf_guess)
    tf_guess = tf_guess.astype(x0.dtype)
    active = jnp.ones(x0.shape[0], bool) if active is None else active
    tau, y = _trivial_guess(model, x0, n_nodes, guess)
    fixed_bvp = PontryaginBVP(model, free_time=False)
    p = jnp.zeros((x0.shape[0], 0), x0.dtype)
    fixed = solver.solve(fixed_bvp, tau, y, p, LandingArgs(x0, tf_guess), active=active)
    warm = active & fixed.success
    free = _free_solve(solver, model, free_time_condition, fixed.tau, fixed.y, x0, tf_guess, warm)
    status = jnp.where(warm, free.status, Status.CONTINUATION_FAILED).astype(free.status.dtype)
    return fixed, eqx.tree_at(lambda s: s.status, free, status)


@eqx.filter_jit
def algorithm_3(
    solver: CollocationSolver,
    model: AbstractOptimalControlProblem,
    x0: Float[Array, "B n"],
    tf_guess: Float[Array, " B"],
    n_steps: int,
    n_nodes: int,
    schedule: Literal["uniform", "geometric"] = "uniform",
    free_time_condition: str = "scaled_hamiltonian",
    march_start: float = 1e-3,
    active: Bool[Array, " B"] | None = None,
) -> tuple[MarchResult, BVPSolution]:
    """The paper's Alg. 3: march the fixed-time BVP (t_f = `tf_guess`) from the terminal state
    to x0 in `n_steps` steps (`schedule` "uniform": s_k = k / K as in the paper; "geometric":
    from `march_start` to 1 with a constant ratio), the first step from `straight_guess`, then
    solve the free-time BVP from the last marching solution with t_f guess `tf_guess`.

    Returns (march, free_solution). The free-time solve runs only where the march reached x0
    (`march.reached`); the other paths report CONTINUATION_FAILED.
    """
    _check(x0, tf_guess)
    tf_guess = tf_guess.astype(x0.dtype)
    if schedule == "uniform":
        s = uniform_schedule(n_steps)
    elif schedule == "geometric":
        s = geometric_schedule(n_steps, march_start)
    else:
        raise ValueError(f"unknown schedule {schedule!r}: use 'uniform' or 'geometric'")
    s = s.astype(x0.dtype)
    fixed_bvp = PontryaginBVP(model, free_time=False)
    march = space_march(solver, fixed_bvp, x0, tf_guess, s, n_nodes, active=active)
    last = march.solution
    free = _free_solve(solver, model, free_time_condition, last.tau, last.y, x0, tf_guess,
                       march.reached)
    status = jnp.where(march.reached, free.status, Status.CONTINUATION_FAILED)
    return march, eqx.tree_at(lambda s: s.status, free, status.astype(free.status.dtype))
