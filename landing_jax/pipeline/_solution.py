"""The result of solving a batch of landing problems end to end."""

import equinox as eqx
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .._status import Status


class LandingSolution(eqx.Module):
    """Optimal landings of a batch of B initial states, sampled on M times per path.

    Rows are in the order of the input x0. A row with `success` False holds NaN trajectories:
    a failed path is never returned as a solution.

    **Fields:**
    - `x0` (B, 12): the initial states.
    - `success` (B,): True iff the path passed the strict check (Newton converged, collocation
      error below tol, boundary, transversality and H(t_f) = 0 conditions hold, t_f > 0, finite).
    - `status` (B,): a `landing_jax.Status` code; `reasons` gives readable text.
    - `tf` (B,), `cost` (B,): optimal final time and cost (NaN where failed).
    - `t` (B, M): times, uniform on [0, t_f] per path.
    - `x`, `lam` (B, M, 12): state and costate; `u`, `thrust` (B, M, 4): controls and rotor
      thrusts; `cost_to_go` (B, M): the remaining cost V(x(t)) along the path.
    - `in_initial_set` (B,): whether x0 lies in the paper's S0 (the box the t_f network and
      the shipped defaults were built on); rows outside it are still solved, and flagged.
    - `error` (B,): the collocation error estimate; `iterations` (B,): Newton iterations in all
      solves; `homotopy_steps` (B,): continuation steps used; `candidate` (B,): which candidate
      homotopy gave the kept extremal (the order of `LandingPipeline`'s march_times, the
      predictor's t_f, then the yaw-wrapped copies, then the `rotated_yaw` candidates; for a
      row solved by the fast path, the rank of the library neighbour it was continued from,
      plus `warm_neighbours` where it came from the second, other-way solve).
    - `fast_path` (B,): the row was solved by warm starts from the library (no homotopy from
      the origin); None where unknown.
    """

    x0: Float[Array, "B 12"]
    success: Bool[Array, " B"]
    status: Int[Array, " B"]
    tf: Float[Array, " B"]
    cost: Float[Array, " B"]
    t: Float[Array, "B M"]
    x: Float[Array, "B M 12"]
    lam: Float[Array, "B M 12"]
    u: Float[Array, "B M 4"]
    thrust: Float[Array, "B M 4"]
    cost_to_go: Float[Array, "B M"]
    in_initial_set: Bool[Array, " B"]
    error: Float[Array, " B"]
    iterations: Int[Array, " B"]
    homotopy_steps: Int[Array, " B"]
    candidate: Int[Array, " B"]
    fast_path: Bool[Array, " B"] | None = None

    @property
    def reasons(self) -> list[str]:
        """A readable reason per path ("converged" for a success)."""
        return [Status(int(s)).message for s in np.asarray(self.status)]
