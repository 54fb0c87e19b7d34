"""What `solve` is told, in three small objects: the problem and its numerics, the warm start,
and (in `_execution`) how a batch runs on this machine.

- `LandingProblem`: the model, the t_f predictor, the final solve's mesh and tolerances, the
  returned samples, and (`Homotopy`) the homotopies from the origin that the full pipeline
  marches. Changing any of it can change an answer.
- `WarmStart`: the fast path: the library of solved landings, the neighbours and starts of
  each state, the warm march, and the check that the kept extremal is the cheapest found
  (`ExtremalCheck`). It changes which extremal is found first and how fast, never what
  counts as a solution.
- `Execution` (`landing_jax.pipeline._execution`): linear algebra, compiled sizes, threads,
  devices, cache. It changes no answer.

Each is an `eqx.Module` with defaults; `dataclasses.replace` or `eqx.tree_at` make variants.
Python floats (tolerances, step-size constants) are arguments of the compiled programs:
changing one does not recompile. Fields marked static (sizes, counts, choices) are part of a
program's identity.
"""

import math

import equinox as eqx

from ..bvp import ChordNewton
from ..continuation import WarmMarch
from ..models import Quadrotor
from ..tf_predictor import AbstractTfPredictor

#: The default `rotated_yaw` candidates: initial yaw turned to +-pi/2, which reach yaw-turn
#: branches that neither the straight nor the wrapped march reaches (docs/history.md, "Against
#: a direct method").
ROTATED_YAW = (0.5 * math.pi, -0.5 * math.pi)


def _default_predictor() -> AbstractTfPredictor:
    from ..tf_predictor import default_predictor

    return default_predictor()


def _default_library():
    from ..warmstart import default_library

    return default_library()


class Homotopy(eqx.Module):
    """The full pipeline's candidate homotopies from the origin (the paper's space marching).

    **Fields:**
    - `march_times`: fixed candidate marching final times; `predictor_time`: also march with
      the t_f predictor's value at x0.
    - `yaw_wrap`: which of those get a yaw-wrapped copy ("all", "predictor" or "none"): the
      yaw is periodic and free at t_f, so x0 with psi0 - 2 pi sign(psi0) is the same problem,
      but the march to it turns the other way round and often reaches the other yaw branch.
    - `rotated_yaw`: more candidates, marched with the predictor's t_f in Earth axes turned
      about the vertical so that the initial yaw is each of these angles (an exact symmetry,
      `Quadrotor.rotated_about_vertical`; the solution is turned back).
    - `schedule`: "adaptive" (per-path step control, at most 2 `n_steps` trials from `start`),
      "geometric" (`n_steps` steps from `start`) or "uniform" (the paper's).
    - `tol`: tolerance of the intermediate marching solves (they are warm starts);
      `newton`: their Newton method (small budgets: a batch step lasts as long as its slowest
      path, and a failed adaptive step is retried smaller).
    """

    march_times: tuple[float, ...] = eqx.field(static=True, default=(24.0,))
    predictor_time: bool = eqx.field(static=True, default=True)
    yaw_wrap: str = eqx.field(static=True, default="all")
    rotated_yaw: tuple[float, ...] = eqx.field(static=True, default=ROTATED_YAW)
    schedule: str = eqx.field(static=True, default="adaptive")
    n_steps: int = eqx.field(static=True, default=30)
    start: float = eqx.field(static=True, default=1e-3)
    tol: float = 1e-2
    newton: ChordNewton = ChordNewton(max_iterations=8, max_jacobians=3)

    def __check_init__(self):
        if self.yaw_wrap not in ("none", "predictor", "all"):
            raise ValueError(f"yaw_wrap must be 'none', 'predictor' or 'all', got {self.yaw_wrap!r}")
        if self.schedule not in ("adaptive", "geometric", "uniform"):
            raise ValueError(f"unknown schedule {self.schedule!r}")

    def wrapped(self) -> tuple[bool, ...]:
        """Per t_f candidate (march_times, then the predictor's): whether it gets a wrapped copy."""
        flags = [self.yaw_wrap == "all"] * len(self.march_times)
        if self.predictor_time:
            flags.append(self.yaw_wrap != "none")
        return tuple(flags)

    @property
    def n_candidates(self) -> int:
        flags = self.wrapped()
        return len(flags) + sum(flags) + len(self.rotated_yaw)


class LandingProblem(eqx.Module):
    """The landing problem and the numerics of its solution.

    **Fields:**
    - `model`: the quadrotor (its arrays can be differentiated).
    - `tf_predictor`: predicts t_f from x0 (a marching time of the full pipeline, the
      free-time guess, and the cheapest-extremal check of the fast path).
    - `n_nodes`: mesh nodes of the final free-time solve; `tol`: its collocation tolerance;
      `bc_tol`: tolerance of the boundary, transversality and H(t_f) = 0 residuals.
    - `refine_fraction`: share of the batch re-solved on a twice finer mesh when the error
      estimate of the final solve is above tol (0: none; those paths fail).
    - `n_times`: samples per returned path, uniform in [0, t_f].
    - `homotopy`: the full pipeline's homotopies from the origin (`Homotopy`).
    """

    model: Quadrotor = eqx.field(default_factory=Quadrotor)
    tf_predictor: AbstractTfPredictor = eqx.field(default_factory=_default_predictor)
    n_nodes: int = eqx.field(static=True, default=81)
    tol: float = 1e-3
    bc_tol: float = 1e-6
    refine_fraction: float = eqx.field(static=True, default=0.125)
    n_times: int = eqx.field(static=True, default=100)
    homotopy: Homotopy = Homotopy()


class ExtremalCheck(eqx.Module):
    """Which rows the fast path solves once more, from library landings of another yaw-turn
    class, to look for a cheaper extremal (docs/results.md, "The cheapest extremal"): the kept one is the
    cheapest verified extremal found.

    **Fields:**
    - `turn`: rows whose extremal turns by more than this in yaw (rad) are solved again from
      the landings that turn the other way (mirror branches compete where the turn is large).
    - `tf_margin`: rows whose t_f exceeds the t_f predictor's by more than this (s) are solved
      again from the landings of the yaw-turn classes their extremal is not in: a cheaper branch
      lands sooner than the one found (the cost counts t_f), and the predictor, fitted to the
      cheapest landings, says how soon. 0: every row that lands later than predicted (about
      half); 0.15 missed 2 and 8 rows of 1000 on fresh seeds where 0 missed 1 and 4
      (docs/results.md, "The cheapest extremal").
    - `mirror`: rows whose extremal turns by more than this in yaw (rad), but not more than
      `turn`, are solved again from the landings that turn the other way (either far or not):
      a turn of 1.5 rad one way and its mirror the other way are both in the small class, and
      on 1000 S0 states of seed 2905 all four rows costlier than the cheapest extremal found
      turned 1.48 to 1.84 rad while the cheaper one turned the other way (docs/results.md,
      "The cheapest extremal"). Such a row is also solved from the landings that turn far the
      other way: a march from the nearest opposite landing can cross back to the row's own
      branch (row 742 of seed 2905), and one from a far-turning landing then finds the mirror.
    - `near`: rows whose extremal turns by at most `mirror` (any turn where `mirror` is None),
      and whose nearest far-turning library landing (more than 2 rad) is at most `near` times
      as far as the nearest small-turning one (`LandingLibrary.far_ratio`), are solved again
      from the far-turning landings of both sides: a far branch may exist where far-turning
      landings are as near as small-turning ones (row 325 of seed 2904, 0.24% cheaper by a
      2.44 rad turn, on time for the t_f rule, at a ratio of 1.02; row 611 of seed 2907, 0.19%
      cheaper, at 1.10). It costs 1.06x the time on 1000 S0 states (docs/results.md, "The
      cheapest extremal").
    - `opposite`: rows whose extremal turns by at most `mirror`, on time for the `tf_margin`
      rule (which solves the late ones from the far classes), are solved again from the
      landings that turn the other way: row 388 of seed 2916 turns +0.25 rad, on time and not
      near, and -1.50 rad from the nearest landings turning right is 0.020% cheaper.
    - `trials`: the warm-march trials of such a solve (over all its starts): a march to an
      extremal that pays is a short one, and the long ones set the pace of the batch.
    - `retry`: where an extra solve found a cheaper extremal, the `turn`, `mirror` and
      `opposite` rules are applied to it in a second round: its pairs not solved yet get
      `trials` trials, and those that failed are solved once more with `retry` trials (None: no
      second round). Row
      700 of seed 2907 turns +4.75 rad after the first round, and its solve from the landings
      turning far right needs more than 16 trials to find the mirror, 0.017% cheaper.
    - `skip_known` (the screen): an extra solve whose march reaches x0 on the extremal the row
      has already (`_stages.SAME_EXTREMAL`: t_f and lambda(0) within 3%) is not solved again on
      the final mesh: most reach it (471 of 659 reached pairs, seed 3902), and their final
      solves, finer meshes and checks only repeat the row's (docs/history.md, 21).
    - `outside`: rows outside the paper's S0 (`in_initial_set` False), where the library's
      landings (all from S0) are far, are solved by the full pipeline too: its homotopies from
      the origin find branches there that the warm starts miss (5.9% cheaper on one state).
      It costs only such rows' time.
    """

    turn: float | None = eqx.field(static=True, default=2.0)
    tf_margin: float | None = eqx.field(static=True, default=0.0)
    mirror: float | None = eqx.field(static=True, default=1.0)
    near: float | None = eqx.field(static=True, default=1.15)
    opposite: bool = eqx.field(static=True, default=True)
    trials: int = eqx.field(static=True, default=16)
    retry: int | None = eqx.field(static=True, default=64)
    skip_known: bool = eqx.field(static=True, default=True)
    outside: bool = eqx.field(static=True, default=True)


class WarmStart(eqx.Module):
    """The fast path: continuation from solved landings of a library.

    **Fields:**
    - `library`: the solved landings (`LandingLibrary`; None: no fast path, the full
      pipeline alone).
    - `neighbours`: candidates per state (its nearest library landings); `attempts`: starts
      per candidate (a march that gives up starts again from the next unused neighbour).
    - `by_turn`: draw the neighbours alternately from the landings that turn each way in yaw
      (`neighbours * attempts` must then be even).
    - `nodes`: mesh nodes of the warm march; `march`: its step control (`WarmMarch`). 31,
      not 41: the march's Newton loops are most of the fast path's time, and their cost
      grows with the nodes; the final solve on `LandingProblem.n_nodes` nodes is as strict.
      With the uniform final mesh, 0.79-0.80x the time of 41 nodes and the adapted mesh on
      1000 states, the same extremals (docs/history.md, 20.4).
    - `adapt_mesh`: move the final solve's nodes to equidistribute the error estimate of the
      march's solution before its Newton iterations. Off: that estimate is the coarse
      march's interpolation error more than the solution's, and from a 31-node march the
      adapted meshes left 4 of 1000 rows above `verify`'s segment defect of 1e-4 (seed 2916),
      where the uniform mesh leaves none (and 2 of seed 2907's, late landings just above);
      `solve_verified` solves such rows again on a finer mesh.
    - `mesh_refinements`: refinement rounds of the final solve on `LandingProblem.n_nodes`
      nodes (the rows still above tol get the twice finer mesh, on `refine_fraction` of
      the batch).
    - `refine_fraction`: share of a program's rows solved at once on that finer mesh (0:
      none; those paths fail). 1: the fast path gathers the rows that need it from every
      program of a batch into full programs (`Stages.warm_rows`), so every row of a
      program needs it, and those solves took 0.32x the time of each program solving its
      own, one row at a time (docs/history.md 24.4). Each row's Newton iteration is its own
      either way: it changes no answer beyond rounding.
    - `check`: which rows are solved once more for a cheaper extremal (`ExtremalCheck`; None:
      none).
    """

    library: object = eqx.field(default_factory=_default_library)
    neighbours: int = eqx.field(static=True, default=1)
    attempts: int = eqx.field(static=True, default=4)
    by_turn: bool = eqx.field(static=True, default=False)
    nodes: int = eqx.field(static=True, default=31)
    adapt_mesh: bool = eqx.field(static=True, default=False)
    march: WarmMarch = WarmMarch(first_step=0.5)
    mesh_refinements: int = eqx.field(static=True, default=1)
    refine_fraction: float = eqx.field(static=True, default=1.0)
    check: ExtremalCheck | None = ExtremalCheck()

    def __check_init__(self):
        if self.by_turn and (self.neighbours * self.attempts) % 2:
            raise ValueError("by_turn draws neighbours from both yaw-turn directions in turn, so "
                             f"neighbours * attempts must be even, got {self.neighbours} * {self.attempts}")
