"""The pipeline's stages: the compiled programs that the cascade (`_cascade`) runs.

Each stage is a method of `LandingPipeline`, a function of fixed-shape batches:

- `front(x0, turn, budget) -> Candidates`: the fast path. Each x0 takes its nearest library
  landings (of the yaw-turn class `turn` asks for), turned to its initial yaw (an exact
  symmetry), continues them to x0 by the free-time warm march on `WarmStart.nodes` nodes, and
  solves the free-time problem strictly on `LandingProblem.n_nodes` nodes.
- `from_guess(x0, y, tf) -> Candidates`: the fast path's strict solve from a given guess of
  (x, lambda) and t_f per state (a learned warm start), without library or march. Not part of
  the cascade: an entry for experiments with learned guesses.
- `refine(c) -> Candidates`: the rows whose only fault is the error estimate, on a mesh of
  2N - 1 nodes; every row then on that mesh (`pad_candidates` does the same where no row
  needs it: the cascade runs this program only where some row does).
- `assess(c) -> Extremals`: the strict checks, the solutions turned back to x0's axes, and the
  cheapest verified candidate per x0, with its cost and yaw turn (what the cascade compares).
- `full(x0) -> Extremals`: the full pipeline, the paper's method: space marching from the
  origin over `Homotopy.n_candidates` candidate homotopies, the free-time solve, refinement,
  checks and the cheapest verified candidate. Several extremals per state are common, so
  comparing candidates is part of solving, not an extra.
- `conclude(x0, e) -> LandingSolution`: the returned arrays, differentiable with respect to
  x0 and the model's arrays by the implicit function theorem at the converged extremals
  (`_differentiable`): no Newton iteration or homotopy is differentiated.

Nothing in a stage is differentiated but `conclude` (the inputs are stopped), and a bad row
(NaN, |theta| near pi/2) is replaced by a harmless state and reported with its status.
"""

import types

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from .._compaction import Compaction
from .._status import Status
from .._tree import where_batch
from ..bvp import AbstractStaircase, CollocationSolver, implicit_solution
from ..bvp._collocation import _rhs_on
from ..bvp._mesh import hermite_evaluate
from ..continuation import AdaptiveMarch, adaptive_march, geometric_schedule, space_march, uniform_schedule, warm_march
from ..continuation._algorithms import require_positive_final_time
from ..models.quadrotor import in_initial_set
from ..ocp import LandingArgs, PontryaginBVP, cost_to_go, path_cost
from ._config import LandingProblem, WarmStart
from ._solution import LandingSolution

#: |theta| above this is refused: the Euler-angle kinematics is singular at pi/2.
MAX_PITCH = 1.4

#: The relative distance in t_f and in lambda(0) within which a march of the cheapest-extremal
#: check has reached the extremal its row has already (`ExtremalCheck.skip_known`). On 932 such
#: marches from 512 S0 states (seed 3902), those whose final solve gave the row's own extremal
#: ended within 4.5e-3 of it in lambda(0) (4.1e-4 in t_f), those that gave another at 0.36 or
#: more (docs/history.md, 21): two extremals of one x0 differ in their costates at t = 0.
SAME_EXTREMAL = 0.03


class Candidates(eqx.Module):
    """Candidate free-time solutions between the stages (candidate-major rows of C * B;
    `x0` and `in_status` per state), in the axes each was solved in (`cand_turn`)."""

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
    cand_valid: Bool[Array, " CB"]
    march_iterations: Int[Array, " CB"]
    march_steps: Int[Array, " CB"]


class Extremals(eqx.Module):
    """One extremal per state (the kept candidate of a stage, or of the cascade), in x0's axes,
    on a mesh of 2N - 1 nodes: what the cascade compares and `conclude` turns into a solution.

    **Fields:** `tau` (B, M), `y` (B, M, 24) = (x, lambda), `p` (B, 1) = (t_f,): the solution;
    `status` (B,): strict, `Status.SUCCESS` only for a verified extremal; `cost` (B,) (inf
    where failed) and `turn` (B,): its yaw turn psi(t_f) - psi(0) (NaN where failed); `error`,
    `iterations`, `homotopy_steps`, `candidate`: as in `LandingSolution`; `fast` (B,): found
    by the fast path.
    """

    tau: Float[Array, "B M"]
    y: Float[Array, "B M 24"]
    p: Float[Array, "B 1"]
    status: Int[Array, " B"]
    cost: Float[Array, " B"]
    turn: Float[Array, " B"]
    error: Float[Array, " B"]
    iterations: Int[Array, " B"]
    homotopy_steps: Int[Array, " B"]
    candidate: Int[Array, " B"]
    fast: Bool[Array, " B"]


def pad_candidates(c: Candidates) -> Candidates:
    """Return `c` on meshes of 2N - 1 nodes, as `LandingPipeline.refine` leaves them: each
    solution padded at tau = 0 with zero-length intervals (on which it is still an exact
    collocation solution), so that the checks and summaries run once, over one batch."""
    n_total = 2 * c.tau.shape[1] - 1
    tau, y, f = jax.vmap(_pad_start, in_axes=(0, 0, 0, None))(c.tau, c.y, c.f, n_total)
    return eqx.tree_at(lambda c: (c.tau, c.y, c.f), c, (tau, y, f))


class LandingPipeline(eqx.Module):
    """The stages of the method for one configuration (see the module docstring).

    **Fields:** `problem` (`LandingProblem`), `warm` (`WarmStart`), and the execution's
    `linear_solver` and `compaction` (how the Newton iterations and loops run here: they
    change no answer).
    """

    problem: LandingProblem
    warm: WarmStart
    linear_solver: AbstractStaircase
    compaction: Compaction

    # ---- what every stage starts from -------------------------------------------------------
    @staticmethod
    def input_status(x0: Float[Array, "B 12"]) -> Int[Array, " B"]:
        """Return the per-row status of the input: INVALID_INPUT, SINGULAR_ATTITUDE or SUCCESS."""
        finite = jnp.all(jnp.isfinite(x0), axis=-1)
        singular = jnp.abs(jnp.where(finite, x0[:, 7], 0.0)) > MAX_PITCH
        status = jnp.where(finite, Status.SUCCESS, Status.INVALID_INPUT)
        return jnp.where(finite & singular, Status.SINGULAR_ATTITUDE, status).astype(jnp.int32)

    def _prepare(self, x0):
        """Return (input status, valid rows, safe x0, safe x0 without gradient, the model in
        x0's dtype, this pipeline with that model and no gradients)."""
        in_status = self.input_status(x0)
        valid = in_status == Status.SUCCESS
        # Bad rows are replaced by a harmless state so that nothing non-finite enters the batch;
        # they are reported failed with their input status.
        safe_x0_d = jnp.where(valid[:, None], x0, jnp.zeros(12, x0.dtype).at[2].set(10.0))
        # float32 inputs run in float32 throughout (for GPU throughput): the model follows x0.
        model = _as_dtype(self.problem.model, x0.dtype)
        this = _no_gradient(eqx.tree_at(lambda pipe: pipe.problem.model, self, model))
        return in_status, valid, safe_x0_d, jax.lax.stop_gradient(safe_x0_d), model, this

    def _solver(self, tol, newton=None, **options) -> CollocationSolver:
        if newton is not None:
            options["newton"] = newton
        return CollocationSolver(tol=tol, linear_solver=self.linear_solver, compaction=self.compaction, **options)

    @property
    def final_solver(self) -> CollocationSolver:
        """The strict free-time solve of the full pipeline (two mesh refinement rounds)."""
        return self._solver(self.problem.tol, bc_tol=self.problem.bc_tol)

    @property
    def warm_final_solver(self) -> CollocationSolver:
        """The strict free-time solve of the fast path (its mesh adapted to the guess first where
        `WarmStart.adapt_mesh`)."""
        return self._solver(self.problem.tol, bc_tol=self.problem.bc_tol,
                            max_mesh_refinements=self.warm.mesh_refinements, adapt_initial_mesh=self.warm.adapt_mesh)

    # ---- the fast path ----------------------------------------------------------------------
    def front(self, x0: Float[Array, "B 12"], turn: Int[Array, " B"], trial_budget: Int[Array, " B"],
              own: Float[Array, "B 13"] | None = None) -> Candidates:
        """The warm marches and the strict free-time solve on `n_nodes` nodes.

        **Arguments:**
        - `x0`: (B, 12) initial states.
        - `turn`: (B,) the yaw-turn class of the library landings each row starts from
          (`LandingLibrary.nearest`; 0: the nearest of any).
        - `trial_budget`: (B,) warm-march trials of each candidate over all its starts.
        - `own`: (B, 13) the (t_f, lambda(0)) of the extremal each row has already, where the
          cheapest-extremal check solves it again (NaN where none; None: no row has one). A
          march that reaches x0 within `SAME_EXTREMAL` of it is not solved again on `n_nodes`
          nodes, and reports `Status.KNOWN_EXTREMAL`.

        **Returns:**
        The `Candidates` (`WarmStart.neighbours` per state), with a strict status each.
        """
        warm = self.warm
        if warm.library is None:
            raise ValueError("the fast path needs a library (WarmStart.library)")
        batch, dtype = x0.shape[0], x0.dtype
        in_status, valid, safe_x0_d, safe_x0, _, this = self._prepare(x0)
        k, n_starts = warm.neighbours, warm.attempts
        free = _free_bvp(this.problem.model)
        library = this.warm.library
        # Candidate-major rows: row c * B + b starts from x0 b's c-th nearest landing, and after
        # a failed march from its (c + k)-th, (c + 2k)-th, ...
        index = library.nearest(this.problem.model, safe_x0, k * n_starts, warm.by_turn, turn)  # (B, k R)
        index = index.reshape(batch, n_starts, k).transpose(2, 0, 1).reshape(k * batch, n_starts)
        cand_x0 = jnp.tile(safe_x0, (k, 1))
        tau = jnp.linspace(0.0, 1.0, warm.nodes, dtype=dtype)
        x_start, y, tf = jax.vmap(
            lambda i: library.warm_starts(this.problem.model, free.pmp, cand_x0, i, tau), in_axes=1, out_axes=1
        )(index)
        march_solver = self._solver(this.problem.homotopy.tol, this.problem.homotopy.newton,
                                    max_mesh_refinements=0, estimate_error=False)
        cand_valid = jnp.tile(valid, k)
        control = eqx.tree_at(lambda m: m.compaction, this.warm.march, self.compaction)
        march = warm_march(march_solver, free, x_start, jnp.tile(tau, (k * batch, 1)), y, tf, cand_x0, control,
                           active=cand_valid, trial_budget=jnp.tile(trial_budget, k))
        guess, reached = march.solution, march.reached
        known = jnp.zeros_like(reached) if own is None else reached & _same_extremal(guess, jnp.tile(own, (k, 1)))
        # Onto the final mesh: the march's coarse mesh is for warm starts only.
        fine_tau = jnp.linspace(0.0, 1.0, self.problem.n_nodes, dtype=dtype)
        fine_y = jax.vmap(lambda t, y_, f_: hermite_evaluate(t, y_, f_, fine_tau)[0])(guess.tau, guess.y, guess.f)
        guess = eqx.tree_at(lambda g: (g.tau, g.y), guess, (jnp.tile(fine_tau, (k * batch, 1)), fine_y))
        zero_turn = jnp.zeros(k * batch, dtype)
        c = self._final_solve(x0, in_status, guess, reached & ~known, cand_x0, guess.p[:, 0], zero_turn,
                              cand_valid, march.iterations, march.steps, self.warm_final_solver)
        return eqx.tree_at(lambda c: c.status, c, jnp.where(known, Status.KNOWN_EXTREMAL, c.status).astype(jnp.int32))

    def from_guess(self, x0: Float[Array, "B 12"], y: Float[Array, "B N 24"], tf: Float[Array, " B"],
                   solver: CollocationSolver | None = None) -> Candidates:
        """The fast path's strict free-time solve from a given guess per state, without a march:
        for a learned warm start (a closed loop's path and a costate network's lambda along it,
        `landing_jax.control.closed_loop_guess`).

        **Arguments:**
        - `x0`: (B, 12) initial states.
        - `y`: (B, N, 24) the guess of (x, lambda) at N = `problem.n_nodes` nodes uniform in
          tau = t / t_f. A row whose guess is not finite fails alone (CONTINUATION_FAILED).
        - `tf`: (B,) the guess of t_f (positive).
        - `solver`: the strict free-time solve (default: the fast path's, `warm_final_solver`).

        **Returns:**
        The `Candidates`, one per state, with a strict status each: `refine`, `assess` and
        `conclude` take them on as they take those of `front`.
        """
        batch, dtype = x0.shape[0], x0.dtype
        if y.shape != (batch, self.problem.n_nodes, 24) or tf.shape != (batch,):
            raise ValueError(f"expected y ({batch}, {self.problem.n_nodes}, 24) and tf ({batch},), "
                             f"got {y.shape} and {tf.shape}")
        in_status, valid, _, safe_x0, _, _ = self._prepare(x0)
        usable = valid & jnp.all(jnp.isfinite(y), axis=(1, 2)) & jnp.isfinite(tf) & (tf > 0)
        # rows that are not solved still need finite values in the batch
        y = jnp.where(usable[:, None, None], y, 0.0).astype(dtype)
        tf = jnp.where(usable, tf, 1.0).astype(dtype)
        tau = jnp.tile(jnp.linspace(0.0, 1.0, self.problem.n_nodes, dtype=dtype), (batch, 1))
        guess = types.SimpleNamespace(tau=tau, y=y, p=tf[:, None])
        zeros = jnp.zeros(batch, jnp.int32)
        solver = self.warm_final_solver if solver is None else solver
        return self._final_solve(x0, in_status, guess, usable, safe_x0, tf, jnp.zeros(batch, dtype), valid,
                                 zeros, zeros, solver)

    def refine(self, c: Candidates) -> Candidates:
        """The (2N - 1)-node solve of the fast path's rows that need it (`_refine`)."""
        return self._refine(c, self.warm_final_solver, self.warm.refine_fraction)

    def assess(self, c: Candidates) -> "Extremals":
        """The fast path's strict checks and cheapest verified candidate per x0 (`_assess`)."""
        return self._assess(c, True)

    # ---- the full pipeline ------------------------------------------------------------------
    def full(self, x0: Float[Array, "B 12"]) -> "Extremals":
        """The homotopies from the origin, the free-time solve, refinement, strict checks and
        the cheapest verified candidate per x0 (see the module docstring)."""
        model = self.problem.model
        if getattr(model, "trig", None) == "polynomial":
            # The fallback of a few rows keeps libm's sin and cos: with the polynomials its
            # program was 39.1 MB against 22.3 MB in the cache folder, and the pipeline
            # benchmark's peak RSS 2.35 GB against 1.56 GB (docs/history.md 24.3); the answers
            # differ by rounding.
            return eqx.tree_at(lambda p: p.problem.model, self, model.with_trig("libm"))._full(x0)
        return self._full(x0)

    def _full(self, x0):
        homotopy = self.problem.homotopy
        batch, dtype = x0.shape[0], x0.dtype
        in_status, valid, _, safe_x0, model, this = self._prepare(x0)
        tf_pred = jnp.clip(this.problem.tf_predictor(safe_x0).astype(dtype), 1.0, 60.0)

        times = [jnp.full(batch, t, dtype) for t in homotopy.march_times]
        if homotopy.predictor_time:
            times.append(tf_pred)
        # Each candidate solves the problem in Earth axes turned by an angle about the vertical
        # (an exact symmetry): 0, then for the yaw-wrapped copies -2 pi sign(psi0) (a pure yaw
        # shift: the same state, marched the other way round), then for `rotated_yaw` the
        # angles that make the initial yaw each of those.
        wrap_shift = jnp.where(safe_x0[:, 8] >= 0, -2 * jnp.pi, 2 * jnp.pi).astype(dtype)
        turns = [jnp.zeros(batch, dtype)] * len(times)
        wrapped = [t for t, flag in zip(times, homotopy.wrapped()) if flag]
        times, turns = times + wrapped, turns + [wrap_shift] * len(wrapped)
        for yaw in homotopy.rotated_yaw:
            times.append(tf_pred)
            turns.append((yaw - safe_x0[:, 8]).astype(dtype))
        n_cand = len(times)
        cand_tf = jnp.concatenate(times)  # (C B,), candidate-major
        cand_turn = jnp.concatenate(turns)
        cand_x0 = jnp.tile(safe_x0, (n_cand, 1))
        cand_valid = jnp.tile(valid, n_cand)
        # The problems the homotopies solve; their solutions are turned back in `_assess`.
        march_x0, _ = model.rotated_about_vertical(cand_x0, jnp.zeros_like(cand_x0), cand_turn)

        fixed = PontryaginBVP(this.problem.model, free_time=False)
        march_solver = self._solver(homotopy.tol, homotopy.newton)
        if homotopy.schedule == "adaptive":
            control = AdaptiveMarch(start=homotopy.start, max_trials=2 * homotopy.n_steps,
                                    compaction=self.compaction)
            march = adaptive_march(march_solver, fixed, march_x0, cand_tf, self.problem.n_nodes, control,
                                   active=cand_valid)
        else:
            schedule = (geometric_schedule(homotopy.n_steps, homotopy.start) if homotopy.schedule == "geometric"
                        else uniform_schedule(homotopy.n_steps))
            march = space_march(march_solver, fixed, march_x0, cand_tf, schedule, self.problem.n_nodes,
                                active=cand_valid)
        c = self._final_solve(x0, in_status, march.solution, march.reached, march_x0, cand_tf, cand_turn,
                              cand_valid, march.iterations, march.steps, self.final_solver)
        return self._assess(self._refine(c, self.final_solver, self.problem.refine_fraction), False)

    # ---- shared pieces ----------------------------------------------------------------------
    def _final_solve(self, x0, in_status, guess, reached, march_x0, cand_tf, cand_turn, cand_valid,
                     march_iterations, march_steps, final_solver) -> Candidates:
        """The strict free-time solve from each candidate's guess (N nodes)."""
        *_, this = self._prepare(x0)
        free = _free_bvp(this.problem.model)
        guess_p = cand_tf[:, None] if guess.p.shape[1] == 0 else guess.p
        sol = final_solver.solve(free, guess.tau, guess.y, guess_p, LandingArgs(march_x0, cand_tf), active=reached)
        sol = require_positive_final_time(sol)
        status = jnp.where(reached, sol.status, Status.CONTINUATION_FAILED).astype(jnp.int32)
        return Candidates(x0=x0, in_status=in_status, tau=sol.tau, y=sol.y, f=sol.f, p=sol.p, status=status,
                          error=sol.error, iterations=sol.iterations, march_x0=march_x0, cand_tf=cand_tf,
                          cand_turn=cand_turn, cand_valid=cand_valid, march_iterations=march_iterations,
                          march_steps=march_steps)

    def _refine(self, c: Candidates, final_solver: CollocationSolver, refine_fraction: float) -> Candidates:
        """Re-solve on a mesh of 2N - 1 nodes the candidates whose only fault is the error
        estimate, and put every candidate on that mesh (`pad_candidates`). Without rows that
        need it the solve changes nothing, so `pad_candidates` alone gives the same result.

        The solve runs on a sub-batch of `refine_fraction` of the rows (static shapes), again
        and again until every row that needs it has had it: a row is refined whatever the other
        rows of its batch need, so its answer does not depend on them (each row's solve is
        independent of the others')."""
        padded = pad_candidates(c)
        if refine_fraction <= 0:
            return padded
        *_, this = self._prepare(c.x0)
        free = _free_bvp(this.problem.model)
        sub_batch = max(1, int(round(refine_fraction * c.status.shape[0])))

        def one_sub_batch(carry):
            out, waiting = carry
            # the first sub_batch rows still waiting (a compacted sub-batch)
            idx = jnp.argsort(~waiting, stable=True)[:sub_batch]
            todo = waiting[idx]
            fine_tau = jax.vmap(_halve_intervals)(c.tau[idx])
            fine_y = jax.vmap(lambda t, y, f, u: hermite_evaluate(t, y, f, u)[0])(c.tau[idx], c.y[idx], c.f[idx],
                                                                                  fine_tau)
            sub_args = LandingArgs(c.march_x0[idx], c.cand_tf[idx])
            fine = require_positive_final_time(final_solver.solve(free, fine_tau, fine_y, c.p[idx], sub_args,
                                                                  active=todo))
            better = todo & fine.success
            rows = lambda coarse, refined: coarse.at[idx].set(where_batch(better, refined, coarse[idx]))
            out = eqx.tree_at(
                lambda c: (c.tau, c.y, c.f, c.p, c.status, c.error, c.iterations),
                out,
                (rows(out.tau, fine.tau), rows(out.y, fine.y), rows(out.f, fine.f), rows(out.p, fine.p),
                 rows(out.status, fine.status.astype(jnp.int32)), rows(out.error, fine.error),
                 out.iterations.at[idx].add(jnp.where(better, fine.iterations, 0))),
            )
            return out, waiting.at[idx].set(False)

        needs = c.status == Status.TOLERANCE_NOT_MET
        out, _ = jax.lax.while_loop(lambda carry: jnp.any(carry[1]), one_sub_batch, (padded, needs))
        return out

    def _assess(self, c: Candidates, fast: bool) -> "Extremals":
        """Strict checks of every candidate (turned back to x0's axes) and the cheapest verified
        one per x0; a failed x0 reports its first candidate's reason."""
        batch = c.x0.shape[0]
        n_cand = c.cand_tf.shape[0] // batch
        *_, model, this = self._prepare(c.x0)
        free = _free_bvp(this.problem.model)
        # Back to the problem from x0: the turned-back path solves it exactly (f is recomputed).
        x_back, lam_back = model.rotated_about_vertical(c.y[..., :12], c.y[..., 12:], -c.cand_turn[:, None])
        y = jax.lax.stop_gradient(jnp.concatenate([x_back, lam_back], axis=-1))
        args = LandingArgs(jnp.tile(c.x0, (n_cand, 1)), c.p[:, 0])
        f = jax.vmap(_rhs_on, in_axes=(None, 0, 0, 0, 0))(free, c.tau, y, c.p, args)
        cost = jax.vmap(path_cost, in_axes=(None, 0, 0, 0, 0))(free.pmp, c.tau, y, f, c.p[:, 0])
        finite = jnp.isfinite(cost) & jnp.all(jnp.isfinite(y), axis=(1, 2)) & jnp.all(jnp.isfinite(f), axis=(1, 2))
        status = jnp.where((c.status == Status.SUCCESS) & ~finite, Status.NONFINITE, c.status)
        status = jnp.where(c.cand_valid, status, jnp.tile(c.in_status, n_cand))
        ok = status == Status.SUCCESS
        cost_c = jnp.where(ok, cost, jnp.inf).reshape(n_cand, batch)
        best = jnp.argmin(cost_c, axis=0)
        pick = best * batch + jnp.arange(batch)
        success = ok[pick]
        first_fail = jnp.where(success, pick, jnp.arange(batch))
        turn = y[:, -1, 8] - y[:, 0, 8]
        return Extremals(
            tau=c.tau[pick], y=y[pick], p=c.p[pick],
            status=jnp.where(success, Status.SUCCESS, status[first_fail]).astype(jnp.int32),
            cost=jnp.where(success, cost[pick], jnp.inf), turn=jnp.where(success, turn[pick], jnp.nan),
            error=c.error[pick], iterations=c.iterations[pick] + c.march_iterations[pick],
            homotopy_steps=c.march_steps[pick], candidate=jnp.where(success, best, -1).astype(jnp.int32),
            fast=success & fast)

    # ---- the returned solution --------------------------------------------------------------
    def conclude(self, x0: Float[Array, "B 12"], e: Extremals) -> LandingSolution:
        """Return the `LandingSolution` of the extremals `e` of x0: trajectories sampled at
        `n_times` uniform times, cost, cost-to-go, controls and thrusts, NaN where failed;
        differentiable with respect to x0 and the model's arrays (`_differentiable`)."""
        dtype = x0.dtype
        _, _, safe_x0_d, _, model, _ = self._prepare(x0)
        free_d = _free_bvp(model)
        e = jax.lax.stop_gradient(e)
        success = e.status == Status.SUCCESS
        s = jnp.linspace(0.0, 1.0, self.problem.n_times, dtype=dtype)
        y, p, f = _differentiable(free_d, e.tau, e.y, e.p, LandingArgs(safe_x0_d, e.p[:, 0]), success)
        tf = p[:, 0]
        cost = jax.vmap(path_cost, in_axes=(None, 0, 0, 0, 0))(free_d.pmp, e.tau, y, f, tf)
        ys = jax.vmap(lambda t, y_, f_: hermite_evaluate(t, y_, f_, s)[0])(e.tau, y, f)
        ctg = jax.vmap(cost_to_go, in_axes=(None, 0, 0, 0, 0, None))(free_d.pmp, e.tau, y, f, tf, s)
        xs, lams = ys[..., :12], ys[..., 12:]
        us = jax.vmap(jax.vmap(free_d.pmp.optimal_control))(xs, lams)

        def masked(a):
            m = success.reshape(success.shape + (1,) * (a.ndim - 1))
            return jnp.where(m, a, jnp.nan)

        return LandingSolution(
            x0=x0, success=success, status=e.status, tf=masked(tf), cost=masked(cost),
            t=masked(s[None] * tf[:, None]), x=masked(xs), lam=masked(lams), u=masked(us),
            thrust=masked(model.rotor_thrusts(us).astype(dtype)), cost_to_go=masked(ctg),
            in_initial_set=in_initial_set(jax.lax.stop_gradient(x0)), error=e.error, iterations=e.iterations,
            homotopy_steps=e.homotopy_steps, candidate=e.candidate, fast_path=e.fast & success)


def _same_extremal(guess, own):
    """Whether each march's end (`guess`: tau, y, p) is within `SAME_EXTREMAL` of `own`'s
    (t_f, lambda(0)) (False where `own` is NaN). The march runs in x0's own axes (the library
    landings are turned to x0's yaw), so its costates compare with the row's directly."""
    tf, lam0 = guess.p[:, 0], guess.y[:, 0, 12:]
    near_tf = jnp.abs(tf - own[:, 0]) <= SAME_EXTREMAL * jnp.abs(own[:, 0])
    near_lam = jnp.linalg.norm(lam0 - own[:, 1:], axis=1) <= SAME_EXTREMAL * jnp.linalg.norm(own[:, 1:], axis=1)
    return near_tf & near_lam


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
