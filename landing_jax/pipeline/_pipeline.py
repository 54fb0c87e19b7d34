"""The whole method for a batch of initial states, as one jit-compiled function.

For each x0 the pipeline builds C candidate homotopies (by default six: the marching final
times t_f = 24 (the paper's) and the t_f predictor's value at x0, each marched straight to x0
and yaw-wrapped, and two more with the predictor's t_f in Earth axes turned so that the initial
yaw is +-pi/2), runs them all as one batch of B * C paths (space marching of the fixed-time
problem, then the free-time solve), checks every candidate strictly, and keeps the cheapest
verified extremal per x0.

The default march is the adaptive one (per-path steps, small Newton budgets per step; a
failed step is retried smaller), which solved more states than the geometric schedule with the
same budgets (docs/results.md, "Marching designs"). Several extremals per state are common, so
comparing candidates is part of solving, not an extra.

`warm_call` is the fast path: continuation from solved landings of a library instead of from
the origin (`landing_jax.solve` runs it first; see `landing_jax.pipeline._cascade`).
"""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from .._compaction import Compaction
from .._status import Status
from .._tree import where_batch
from ..bvp import ChordNewton, CollocationSolver, implicit_solution
from ..bvp._collocation import _rhs_on
from ..bvp._linear import AbstractStaircase
from ..bvp._mesh import hermite_evaluate
from ..continuation import (
    AdaptiveMarch,
    WarmMarch,
    adaptive_march,
    geometric_schedule,
    space_march,
    uniform_schedule,
    warm_march,
)
from ..continuation._algorithms import require_positive_final_time
from ..models import Quadrotor
from ..models.quadrotor import in_initial_set
from ..ocp import LandingArgs, PontryaginBVP, cost_to_go, path_cost
from ..tf_predictor import AbstractTfPredictor, ConstantTfPredictor
from ..warmstart import LandingLibrary
from ._solution import LandingSolution

#: The default `rotated_yaw` candidates: initial yaw turned to +-pi/2, which reach yaw-turn
#: branches that neither the straight nor the wrapped march reaches (docs/results.md, "Against a
#: direct method").
ROTATED_YAW = (0.5 * math.pi, -0.5 * math.pi)

#: |theta| above this is refused: the Euler-angle kinematics is singular at pi/2.
MAX_PITCH = 1.4


class Candidates(eqx.Module):
    """The candidates' free-time solutions between the pipeline's stages (candidate-major rows
    of C * B; `x0` and `in_status` per state), with what the strict checks and the choice of
    the cheapest candidate need (`LandingPipeline._conclude`)."""

    x0: Float[Array, "B 12"]
    in_status: Int[Array, " B"]
    tau: Float[Array, "CB N"]
    y: Float[Array, "CB N 24"]
    f: Float[Array, "CB N 24"]
    p: Float[Array, "CB 1"]
    status: Int[Array, " CB"]
    error: Float[Array, " CB"]
    iterations: Int[Array, " CB"]
    march_x0: Float[Array, "CB 12"]
    cand_tf: Float[Array, " CB"]
    cand_turn: Float[Array, " CB"]
    cand_x0_d: Float[Array, "CB 12"]
    cand_valid: Bool[Array, " CB"]
    march_iterations: Int[Array, " CB"]
    march_steps: Int[Array, " CB"]


def pad_candidates(c: Candidates) -> Candidates:
    """Return `c` on meshes of 2N - 1 nodes, as `LandingPipeline._refine` leaves them: each
    solution padded at tau = 0 with zero-length intervals (on which it is still an exact
    collocation solution), so that the checks and summaries run once, over one batch."""
    n_total = 2 * c.tau.shape[1] - 1
    tau, y, f = jax.vmap(_pad_start, in_axes=(0, 0, 0, None))(c.tau, c.y, c.f, n_total)
    return eqx.tree_at(lambda c: (c.tau, c.y, c.f), c, (tau, y, f))


class LandingPipeline(eqx.Module):
    """Space marching + free-time solve over candidate homotopies, with strict checks.

    **Fields:**
    - `model`: the quadrotor.
    - `tf_predictor`: predicts t_f from x0 (a candidate marching time and the free-time guess).
    - `march_times`: fixed candidate marching final times, besides the predictor's own value.
    - `yaw_wrap`: which of those candidates also get a yaw-wrapped copy ("all", the default;
      "predictor"; or "none"). The yaw angle is periodic and free at t_f, so x0 with
      psi0 - 2 pi sign(psi0) is the same landing problem, but marching to it from the origin
      turns the homotopy the other way round in yaw and often reaches the other yaw-turn
      branch, which for psi0 near +-pi is often the cheaper one (docs/results.md). A copy's
      solution is shifted back by 2 pi in psi, and
      the cheapest verified candidate is kept as for any other. Each copy adds B rows.
    - `rotated_yaw`: more candidates, marched with the predictor's t_f in Earth axes turned
      about the vertical so that the initial yaw is each of these angles (the problem is
      invariant under that turn, `Quadrotor.rotated_about_vertical`; the solution is turned
      back). The homotopy then turns through a different yaw range and can reach yaw-turn
      branches that neither the straight nor the wrapped march reaches. Each adds B rows.
    - `n_steps`, `schedule`: marching steps and "geometric" (from `march_start`), "uniform"
      (the paper's) or "adaptive" (per-path step control, at most 2 `n_steps` trials).
    - `n_nodes`: mesh nodes; `tol`: collocation tolerance of the final free-time solve;
      `march_tol`: looser tolerance of the intermediate marching steps (they are warm starts);
      `march_max_iterations`, `march_max_jacobians`: Newton budget per marching step (a batch
      step lasts as long as its slowest path, so small budgets bound the cost of hard paths;
      the adaptive march retries a failed step with a smaller one).
    - `bc_tol`: tolerance on the boundary, transversality and H(t_f) = 0 residuals.
    - `refine_fraction`: size of the sub-batch re-solved on a twice finer mesh when the error
      estimate of the final solve is above tol (as a fraction of the candidate batch; 0: no
      such solve, and those paths fail with TOLERANCE_NOT_MET). `warm_refine_fraction`: the
      same for the fast path.
    - `n_times`: samples per path of the returned trajectories, uniform in [0, t_f].
    - `library`: solved landings for the fast path (`warm_call`); None for none.
      `landing_jax.solve` runs `warm_call` first and `__call__` (the homotopies from the
      origin) only on the rows it fails.
    - `warm_neighbours`: candidates per state in `warm_call` (the nearest library landings);
      `warm_attempts`: starts per candidate (a candidate whose march gives up starts again
      from the next unused neighbour: candidate c tries neighbours c, c + K, c + 2K, ...).
    - `warm_nodes`: mesh nodes of the warm march; `warm_control`: its step control.
    - `warm_by_turn`: draw the neighbours alternately from the landings that turn each way in
      yaw, nearest first in each (`LandingLibrary.nearest`), instead of the nearest overall:
      with 2 neighbours, one per turn direction. Extremals of nearly equal cost that turn
      opposite ways are common, and a march tends to stay on its neighbour's side.
      `warm_neighbours * warm_attempts` must then be even.
    - `warm_other_way`: a yaw turn (rad). The fast path (`landing_jax.solve`) solves every row
      once, then once more, from the landings that turn the other way in yaw, the rows whose
      solution turns by more than this (and the rows it failed), and keeps the cheaper
      verified solution: extremals that turn opposite ways compete where the turn is large,
      and hardly where it is small, so the second solve goes only where it can pay. None: no
      second solve. `warm_other_way_trials`: the warm-march trials (over all starts) of a
      second solve: a march to the other way's extremal that pays is a short one, and the
      long ones set the pace of the batch.
    - `warm_mesh_refinements`: mesh refinement rounds (on `n_nodes` nodes) of the fast path's
      final solve; the rows still above tol then get the (2N - 1)-node solve, as in `__call__`.
      Each round is one more Newton solver in the compiled program.
    - `linear_solver`: `CollocationSolver(linear_solver=)` of every solver (None: this
      machine's default, `landing_jax.bvp.default_staircase`).
    """

    model: Quadrotor
    tf_predictor: AbstractTfPredictor
    march_times: tuple[float, ...] = eqx.field(static=True, default=(24.0,))
    use_predictor_candidate: bool = eqx.field(static=True, default=True)
    yaw_wrap: str = eqx.field(static=True, default="all")
    rotated_yaw: tuple[float, ...] = eqx.field(static=True, default=ROTATED_YAW)
    n_steps: int = eqx.field(static=True, default=30)
    schedule: str = eqx.field(static=True, default="adaptive")
    march_start: float = eqx.field(static=True, default=1e-3)
    n_nodes: int = eqx.field(static=True, default=81)
    tol: float = eqx.field(static=True, default=1e-3)
    march_tol: float = eqx.field(static=True, default=1e-2)
    march_max_iterations: int = eqx.field(static=True, default=8)
    march_max_jacobians: int = eqx.field(static=True, default=3)
    bc_tol: float = eqx.field(static=True, default=1e-6)
    n_times: int = eqx.field(static=True, default=100)
    refine_fraction: float = eqx.field(static=True, default=0.125)
    library: LandingLibrary | None = None
    warm_neighbours: int = eqx.field(static=True, default=1)
    warm_attempts: int = eqx.field(static=True, default=4)
    warm_nodes: int = eqx.field(static=True, default=41)
    warm_mesh_refinements: int = eqx.field(static=True, default=1)
    warm_by_turn: bool = eqx.field(static=True, default=False)
    warm_other_way: float | None = eqx.field(static=True, default=1.0)
    warm_other_way_trials: int = eqx.field(static=True, default=16)
    warm_refine_fraction: float = eqx.field(static=True, default=0.125)
    warm_control: WarmMarch = WarmMarch(first_step=0.5)
    linear_solver: AbstractStaircase | None = None

    @property
    def _solver_options(self) -> dict:
        """The options that every solver of the pipeline shares."""
        return dict(linear_solver=self.linear_solver)

    def __check_init__(self):
        if self.yaw_wrap not in ("none", "predictor", "all"):
            raise ValueError(f"yaw_wrap must be 'none', 'predictor' or 'all', got {self.yaw_wrap!r}")
        if self.warm_by_turn and (self.warm_neighbours * self.warm_attempts) % 2:
            raise ValueError("warm_by_turn draws neighbours from both yaw-turn directions in turn, so "
                             "warm_neighbours * warm_attempts must be even, got "
                             f"{self.warm_neighbours} * {self.warm_attempts}")

    def _wrapped(self) -> tuple[bool, ...]:
        """Per t_f candidate (march_times, then the predictor's): whether it gets a wrapped copy."""
        flags = [self.yaw_wrap == "all"] * len(self.march_times)
        if self.use_predictor_candidate:
            flags.append(self.yaw_wrap != "none")
        return tuple(flags)

    @property
    def n_candidates(self) -> int:
        flags = self._wrapped()
        return len(flags) + sum(flags) + len(self.rotated_yaw)

    def _schedule(self):
        if self.schedule == "geometric":
            return geometric_schedule(self.n_steps, self.march_start)
        if self.schedule == "uniform":
            return uniform_schedule(self.n_steps)
        raise ValueError(f"unknown schedule {self.schedule!r}")

    def input_status(self, x0: Float[Array, "B 12"]):
        """Return the per-row status of the input: INVALID_INPUT, SINGULAR_ATTITUDE or SUCCESS."""
        finite = jnp.all(jnp.isfinite(x0), axis=-1)
        singular = jnp.abs(jnp.where(finite, x0[:, 7], 0.0)) > MAX_PITCH
        status = jnp.where(finite, Status.SUCCESS, Status.INVALID_INPUT)
        return jnp.where(finite & singular, Status.SINGULAR_ATTITUDE, status).astype(jnp.int32)

    def _prepare(self, x0):
        """Return (input status, valid rows, safe x0, safe x0 without gradient, the model in
        x0's dtype, this pipeline with that model and no gradients): what both paths start from."""
        in_status = self.input_status(x0)
        valid = in_status == Status.SUCCESS
        # Bad rows are replaced by a harmless state so that nothing non-finite enters the batch;
        # they are reported failed with their input status.
        safe_x0_d = jnp.where(valid[:, None], x0, jnp.zeros(12, x0.dtype).at[2].set(10.0))
        # The solve itself is not differentiated (no gradients through Newton iterations or
        # homotopies): derivatives come from the implicit function theorem at the converged
        # solutions (`_differentiable`), with respect to x0 and the model's array fields.
        # float32 inputs run in float32 throughout (for GPU throughput): the model follows x0.
        model = _as_dtype(self.model, x0.dtype)
        this = _no_gradient(eqx.tree_at(lambda pipe: pipe.model, self, model))
        return in_status, valid, safe_x0_d, jax.lax.stop_gradient(safe_x0_d), model, this

    def __call__(self, x0: Float[Array, "B 12"]) -> LandingSolution:
        """Solve the landing problem from each row of x0 (B, 12); see `LandingSolution`."""
        batch = x0.shape[0]
        dtype = x0.dtype
        in_status, valid, safe_x0_d, safe_x0, model, this = self._prepare(x0)
        tf_pred = jnp.clip(this.tf_predictor(safe_x0).astype(dtype), 1.0, 60.0)

        times = [jnp.full(batch, t, dtype) for t in self.march_times]
        if self.use_predictor_candidate:
            times.append(tf_pred)
        # Each candidate solves the problem in Earth axes turned by an angle about the vertical
        # (an exact symmetry): 0, then for the yaw-wrapped copies -2 pi sign(psi0) (a pure yaw
        # shift: the same state, marched the other way round), then for `rotated_yaw` the
        # angles that make the initial yaw o.
        wrap_shift = jnp.where(safe_x0[:, 8] >= 0, -2 * jnp.pi, 2 * jnp.pi).astype(dtype)
        turns = [jnp.zeros(batch, dtype)] * len(times)
        wrapped = [t for t, flag in zip(times, self._wrapped()) if flag]
        times, turns = times + wrapped, turns + [wrap_shift] * len(wrapped)
        for yaw in self.rotated_yaw:
            times.append(tf_pred)
            turns.append((yaw - safe_x0[:, 8]).astype(dtype))
        n_cand = len(times)
        cand_tf = jnp.concatenate(times)  # (C B,), candidate-major
        cand_turn = jnp.concatenate(turns)
        cand_x0 = jnp.tile(safe_x0, (n_cand, 1))
        cand_valid = jnp.tile(valid, n_cand)
        # The problems the homotopies solve; their solutions are turned back below.
        march_x0, _ = model.rotated_about_vertical(cand_x0, jnp.zeros_like(cand_x0), cand_turn)

        fixed = PontryaginBVP(this.model, free_time=False)
        cand_x0_d = jnp.tile(safe_x0_d, (n_cand, 1))
        march_solver = CollocationSolver(tol=self.march_tol,
                                         newton=ChordNewton(max_iterations=self.march_max_iterations,
                                                            max_jacobians=self.march_max_jacobians),
                                         **self._solver_options)

        if self.schedule == "adaptive":
            march = adaptive_march(march_solver, fixed, march_x0, cand_tf, self.n_nodes,
                                   AdaptiveMarch(start=self.march_start, max_trials=2 * self.n_steps),
                                   active=cand_valid)
        else:
            march = space_march(march_solver, fixed, march_x0, cand_tf, self._schedule(),
                                self.n_nodes, active=cand_valid)
        return self._finish(x0, in_status, march.solution, march.reached, march_x0, cand_tf,
                            cand_turn, cand_x0_d, cand_valid, march.iterations, march.steps,
                            fast_path=False)

    def warm_call(self, x0: Float[Array, "B 12"], turn: Int[Array, " B"] | None = None,
                  trial_budget: Int[Array, " B"] | None = None) -> LandingSolution:
        """Solve from each row of x0 by warm starts from the pipeline's `library` alone.

        Each x0 gets `warm_neighbours` candidates: its nearest library landings, turned about
        the vertical to x0's initial yaw and continued to x0 by the warm march on a mesh of
        `warm_nodes` nodes; then the same free-time solve, refinement, strict checks and
        choice of the cheapest candidate as `__call__`. Rows it fails are failures here
        (`landing_jax.solve` re-solves them with `__call__`). `candidate` is the candidate c of
        the kept solution (its first start is the (c + 1)-th nearest landing). `turn` (B,), of
        -1, 0 and +1, restricts rows to the landings that turn that way in yaw
        (`LandingLibrary.nearest`); 0 leaves a row as the pipeline's fields say.
        `trial_budget` (B,) caps each candidate's warm-march trials over all its starts."""
        return self.warm_conclude(self.warm_refine(self.warm_front(x0, turn, trial_budget)))

    @property
    def _warm_final_solver(self) -> CollocationSolver:
        # Each compacted copy of a Newton loop is one more loop body to compile; on sub-batches
        # of fewer than 32 rows it saves less run time than it costs (docs/results.md).
        return CollocationSolver(tol=self.tol, bc_tol=self.bc_tol, max_mesh_refinements=self.warm_mesh_refinements,
                                 adapt_initial_mesh=True, compaction=Compaction((0.25,), 32),
                                 **self._solver_options)

    def warm_front(self, x0: Float[Array, "B 12"], turn: Int[Array, " B"] | None = None,
                   trial_budget: Int[Array, " B"] | None = None) -> Candidates:
        """The first stage of `warm_call`: the warm marches and the strict free-time solve on
        `n_nodes` nodes. `warm_refine` and `warm_conclude` are the others (the cascade runs
        them as separate programs: the (2N - 1)-node solve compiles only if a batch needs it).

        **Arguments:** as `warm_call`.

        **Returns:**
        The `Candidates` (one per state: `warm_neighbours` = 1 by default) on `n_nodes` nodes,
        with a strict status each; `warm_conclude(warm_refine(...))` of it is `warm_call`'s
        result.
        """
        if self.library is None:
            raise ValueError("warm_call needs a pipeline with a library")
        batch = x0.shape[0]
        dtype = x0.dtype
        in_status, valid, safe_x0_d, safe_x0, _, this = self._prepare(x0)
        k, n_starts = self.warm_neighbours, self.warm_attempts
        free = _free_bvp(this.model)
        # Candidate-major rows, as in `__call__`: row c * B + b starts from x0 b's c-th nearest
        # landing, and after a failed march from its (c + k)-th, (c + 2k)-th, ...
        index = this.library.nearest(this.model, safe_x0, k * n_starts, self.warm_by_turn, turn)  # (B, k R)
        index = index.reshape(batch, n_starts, k).transpose(2, 0, 1).reshape(k * batch, n_starts)
        cand_x0 = jnp.tile(safe_x0, (k, 1))
        tau = jnp.linspace(0.0, 1.0, self.warm_nodes, dtype=dtype)
        x_start, y, tf = jax.vmap(
            lambda i: this.library.warm_starts(this.model, free.pmp, cand_x0, i, tau), in_axes=1, out_axes=1
        )(index)
        # Each compacted copy of a Newton loop is one more loop body to compile; on sub-batches
        # of fewer than 32 rows it saves less run time than it costs (docs/results.md).
        march_solver = CollocationSolver(tol=self.march_tol,
                                         newton=ChordNewton(max_iterations=self.march_max_iterations,
                                                            max_jacobians=self.march_max_jacobians),
                                         max_mesh_refinements=0, estimate_error=False,
                                         compaction=Compaction((0.25,), 32), **self._solver_options)
        cand_valid = jnp.tile(valid, k)
        march = warm_march(march_solver, free, x_start, jnp.tile(tau, (k * batch, 1)), y, tf,
                           cand_x0, self.warm_control, active=cand_valid,
                           trial_budget=None if trial_budget is None else jnp.tile(trial_budget, k))
        guess = march.solution
        # Onto the final mesh: the march's coarse mesh is for warm starts only.
        fine_tau = jnp.linspace(0.0, 1.0, self.n_nodes, dtype=dtype)
        fine_y = jax.vmap(lambda t, y_, f_: hermite_evaluate(t, y_, f_, fine_tau)[0])(
            guess.tau, guess.y, guess.f)
        guess = eqx.tree_at(lambda g: (g.tau, g.y), guess,
                            (jnp.tile(fine_tau, (k * batch, 1)), fine_y))
        cand_tf = guess.p[:, 0]
        zero_turn = jnp.zeros(k * batch, dtype)
        return self._final_solve(x0, in_status, guess, march.reached, cand_x0, cand_tf, zero_turn,
                                 jnp.tile(safe_x0_d, (k, 1)), cand_valid, march.iterations,
                                 march.steps, self._warm_final_solver)

    def warm_refine(self, c: Candidates) -> Candidates:
        """The second stage of `warm_call`: the (2N - 1)-node solve of the rows that need it,
        every candidate then on 2N - 1 nodes (`pad_candidates` alone where no row needs it)."""
        return self._refine(c, self._warm_final_solver, self.warm_refine_fraction)

    def warm_conclude(self, c: Candidates) -> LandingSolution:
        """The last stage of `warm_call`: strict checks and the cheapest verified candidate."""
        return self._conclude(c, True)

    def _finish(self, x0, in_status, guess, reached, march_x0, cand_tf, cand_turn, cand_x0_d,
                cand_valid, march_iterations, march_steps, fast_path: bool,
                final_solver: CollocationSolver | None = None,
                refine_fraction: float | None = None) -> LandingSolution:
        """The free-time solve from each candidate's guess, refinement, strict checks, and the
        cheapest verified candidate per x0 (candidate-major rows of C * B): `_final_solve`,
        `_refine` and `_conclude` in one trace."""
        if final_solver is None:
            final_solver = CollocationSolver(tol=self.tol, bc_tol=self.bc_tol, **self._solver_options)
        if refine_fraction is None:
            refine_fraction = self.refine_fraction
        c = self._final_solve(x0, in_status, guess, reached, march_x0, cand_tf, cand_turn, cand_x0_d,
                              cand_valid, march_iterations, march_steps, final_solver)
        return self._conclude(self._refine(c, final_solver, refine_fraction), fast_path)

    def _final_solve(self, x0, in_status, guess, reached, march_x0, cand_tf, cand_turn, cand_x0_d,
                     cand_valid, march_iterations, march_steps, final_solver) -> "Candidates":
        """The strict free-time solve from each candidate's guess (N nodes)."""
        *_, this = self._prepare(x0)
        free = _free_bvp(this.model)
        guess_p = cand_tf[:, None] if guess.p.shape[1] == 0 else guess.p
        sol = final_solver.solve(free, guess.tau, guess.y, guess_p,
                                 LandingArgs(march_x0, cand_tf), active=reached)
        sol = require_positive_final_time(sol)
        status = jnp.where(reached, sol.status, Status.CONTINUATION_FAILED).astype(jnp.int32)
        return Candidates(x0=x0, in_status=in_status, tau=sol.tau, y=sol.y, f=sol.f, p=sol.p,
                          status=status, error=sol.error, iterations=sol.iterations,
                          march_x0=march_x0, cand_tf=cand_tf, cand_turn=cand_turn,
                          cand_x0_d=cand_x0_d, cand_valid=cand_valid,
                          march_iterations=march_iterations, march_steps=march_steps)

    def _refine(self, c: "Candidates", final_solver, refine_fraction: float) -> "Candidates":
        """Re-solve on a mesh of 2N - 1 nodes the candidates whose only fault is the error
        estimate (a sub-batch of `refine_fraction` of the rows), and put every candidate on
        that mesh (`pad_candidates`). Without rows that need it the solve changes nothing, so
        `pad_candidates` alone gives the same result (the cascade then skips this program)."""
        if refine_fraction <= 0:
            return c
        *_, this = self._prepare(c.x0)
        free = _free_bvp(this.model)
        sub_batch = int(round(refine_fraction * c.status.shape[0]))
        # Paths whose only fault is the error estimate get a second solve on a mesh of 2N - 1
        # nodes (each interval halved), in a compacted sub-batch: static shapes.
        needs = c.status == Status.TOLERANCE_NOT_MET
        idx = jnp.argsort(~needs, stable=True)[: max(1, sub_batch)]
        fine_tau = jax.vmap(_halve_intervals)(c.tau[idx])
        fine_y = jax.vmap(lambda t, y, f, u: hermite_evaluate(t, y, f, u)[0])(
            c.tau[idx], c.y[idx], c.f[idx], fine_tau
        )
        sub_args = LandingArgs(c.march_x0[idx], c.cand_tf[idx])
        fine = final_solver.solve(free, fine_tau, fine_y, c.p[idx], sub_args, active=needs[idx])
        fine = require_positive_final_time(fine)
        better = needs[idx] & fine.success
        padded = pad_candidates(c)
        rows = lambda coarse, refined: coarse.at[idx].set(where_batch(better, refined, coarse[idx]))
        return eqx.tree_at(
            lambda c: (c.tau, c.y, c.f, c.p, c.status, c.error, c.iterations),
            padded,
            (rows(padded.tau, fine.tau), rows(padded.y, fine.y), rows(padded.f, fine.f),
             rows(padded.p, fine.p), rows(padded.status, fine.status.astype(jnp.int32)),
             rows(padded.error, fine.error),
             padded.iterations.at[idx].add(jnp.where(better, fine.iterations, 0))),
        )

    def _conclude(self, c: "Candidates", fast_path: bool) -> LandingSolution:
        """Strict checks of every candidate's solution and the cheapest verified one per x0."""
        x0, in_status = c.x0, c.in_status
        batch = x0.shape[0]
        dtype = x0.dtype
        n_cand = c.cand_tf.shape[0] // batch
        *_, model, this = self._prepare(x0)
        free_d = _free_bvp(model)
        tau, y, p, status, error, iterations = c.tau, c.y, c.p, c.status, c.error, c.iterations
        cand_valid, march_iterations, march_steps = c.cand_valid, c.march_iterations, c.march_steps
        cand_tf = c.cand_tf

        # Back to the problem from x0: the turned-back path solves it exactly (f is recomputed).
        x_back, lam_back = model.rotated_about_vertical(y[..., :12], y[..., 12:], -c.cand_turn[:, None])
        y = jnp.concatenate([x_back, lam_back], axis=-1)

        s = jnp.linspace(0.0, 1.0, self.n_times, dtype=dtype)
        y, p, f = _differentiable(free_d, tau, y, p, LandingArgs(c.cand_x0_d, cand_tf),
                                  status == Status.SUCCESS)
        out = self._summarise(free_d, tau, y, p, f, status, s)

        status = jnp.where(cand_valid, out["status"], jnp.tile(in_status, n_cand))
        ok = status == Status.SUCCESS

        # The cheapest verified candidate per x0; a failed x0 reports its first candidate's reason.
        cost_c = jnp.where(ok, out["cost"], jnp.inf).reshape(n_cand, batch)
        best = jnp.argmin(cost_c, axis=0)
        pick = best * batch + jnp.arange(batch)
        success = ok[pick]
        first_fail = jnp.where(success, pick, jnp.arange(batch))
        status_out = jnp.where(success, Status.SUCCESS, status[first_fail]).astype(jnp.int32)
        take = lambda a: a[pick]
        ys = take(out["ys"])
        xs, lams = ys[..., :12], ys[..., 12:]
        us = jax.vmap(jax.vmap(free_d.pmp.optimal_control))(xs, lams)
        tf_out = take(out["tf"])

        def masked(a):
            m = success.reshape(success.shape + (1,) * (a.ndim - 1))
            return jnp.where(m, a, jnp.nan)

        return LandingSolution(
            x0=x0,
            success=success,
            status=status_out,
            tf=masked(tf_out),
            cost=masked(take(out["cost"])),
            t=masked(s[None] * tf_out[:, None]),
            x=masked(xs),
            lam=masked(lams),
            u=masked(us),
            thrust=masked(model.rotor_thrusts(us).astype(dtype)),
            cost_to_go=masked(take(out["ctg"])),
            in_initial_set=in_initial_set(jax.lax.stop_gradient(x0)),
            error=error[pick],
            iterations=iterations[pick] + march_iterations[pick],
            homotopy_steps=march_steps[pick],
            candidate=jnp.where(success, best, -1).astype(jnp.int32),
            fast_path=success & fast_path,
        )

    def _summarise(self, bvp, tau, y, p, f, status, s):
        """Per-path strict status, t_f, cost, samples of y and V at scaled times s."""
        tf = p[:, 0]
        cost = jax.vmap(path_cost, in_axes=(None, 0, 0, 0, 0))(bvp.pmp, tau, y, f, tf)
        ys = jax.vmap(lambda t, y_, f_: hermite_evaluate(t, y_, f_, s)[0])(tau, y, f)
        ctg = jax.vmap(cost_to_go, in_axes=(None, 0, 0, 0, 0, None))(bvp.pmp, tau, y, f, tf, s)
        finite = jnp.isfinite(cost) & jnp.all(jnp.isfinite(ys), axis=(1, 2))
        status = jnp.where((status == Status.SUCCESS) & ~finite, Status.NONFINITE, status)
        return dict(status=status.astype(jnp.int32), tf=tf, cost=cost, ys=ys, ctg=ctg)


def _free_bvp(model) -> PontryaginBVP:
    """The free-time BVP that every final solve of the pipeline solves (the paper's scaled
    Hamiltonian condition t_f H(t_f) = 0)."""
    return PontryaginBVP(model, free_time=True, free_time_condition="scaled_hamiltonian")


def _as_dtype(tree, dtype):
    """Return `tree` with its floating-point arrays cast to `dtype`."""
    return jax.tree.map(lambda a: a.astype(dtype) if eqx.is_inexact_array(a) else a, tree)


def _no_gradient(tree):
    """Return `tree` with gradients stopped at every array leaf."""
    return jax.tree.map(lambda a: jax.lax.stop_gradient(a) if eqx.is_array(a) else a, tree)


def _differentiable(bvp, tau, y, p, args, valid):
    """Return (y, p, f = dy/dtau) per path, differentiable with respect to x0 (in `args`) and
    the model's array fields (in `bvp`) by the implicit function theorem on each fixed mesh.

    Values are unchanged where `valid`; failed paths get finite placeholder values and zero
    derivatives, so that they cannot put NaN into gradients of shared model parameters."""
    y = jnp.where(valid[:, None, None], y, 0.0)
    p = jnp.where(valid[:, None], p, 1.0)
    y, p = jax.vmap(implicit_solution, in_axes=(None, 0, 0, 0, 0, 0))(bvp, tau, y, p, args, valid)
    f = jax.vmap(_rhs_on, in_axes=(None, 0, 0, 0, 0))(bvp, tau, y, p, args)
    return y, p, f


def _pad_start(tau, y, f, n_total):
    """Return (tau, y, f) with the first node repeated to n_total nodes: zero-length intervals
    at tau = 0, on which any collocation solution stays exact and the interpolant is unchanged."""
    pad = n_total - tau.shape[0]
    repeat = lambda a: jnp.concatenate([jnp.repeat(a[:1], pad, axis=0), a], axis=0)
    return repeat(tau), repeat(y), repeat(f)


def _halve_intervals(tau):
    """Return the mesh with every interval halved, (2N - 1,)."""
    mid = 0.5 * (tau[1:] + tau[:-1])
    return jnp.concatenate([jnp.stack([tau[:-1], mid], axis=1).ravel(), tau[-1:]])


def default_pipeline(**options) -> LandingPipeline:
    """Return the shipped default pipeline (options override its fields).

    `tf_predictor` may be a predictor, "default" (the shipped network), "linear" (the
    reference least-squares fit) or the path of a saved predictor. `library` may be a
    `LandingLibrary`, "default" (the shipped one), None (no fast path) or the path of a
    saved library.
    """
    from ..tf_predictor import default_predictor, load_predictor, reference_linear_predictor
    from ..warmstart import default_library, load_library

    library = options.pop("library", "default")
    if isinstance(library, str) and library == "default":
        library = default_library()
    elif isinstance(library, str):
        library = load_library(library)
    options["library"] = library

    predictor = options.pop("tf_predictor", None)
    if predictor is None or predictor == "default":
        predictor = default_predictor()
    elif predictor == "linear":
        predictor = reference_linear_predictor()
    elif isinstance(predictor, str):
        predictor = load_predictor(predictor)
    return LandingPipeline(model=options.pop("model", Quadrotor()), tf_predictor=predictor, **options)


#: The default pipelines `_resolve_pipeline` made, per (hashable) options.
_DEFAULT: dict = {}


def _resolve_pipeline(pipeline: LandingPipeline | None, options: dict) -> LandingPipeline:
    """Return `pipeline`, or the default one with `options`, cached per options."""
    if pipeline is not None:
        if options:
            raise ValueError("pass either a pipeline or options, not both")
        return pipeline
    hashable = not any(isinstance(v, eqx.Module) for v in options.values())
    key = tuple(sorted(options.items())) if hashable else None
    if key is not None and key in _DEFAULT:
        return _DEFAULT[key]
    pipeline = default_pipeline(**options)
    if key is not None:
        _DEFAULT[key] = pipeline
    return pipeline


__all__ = ["LandingPipeline", "default_pipeline", "ConstantTfPredictor"]
