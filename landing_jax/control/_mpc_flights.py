"""The MPC (the paper's section 4) flown as `Flights`, to compare it with state feedbacks.

The MPC is not a state feedback: it tracks the optimal path of its own initial state, so each
row is first solved to optimality (`landing_jax.solve`, the reference), then flown by
`MPC.closed_loop` (zero-order hold every 0.1 s, the plant integrated by diffrax), until it lands
(|g(x)| <= the tolerance at a sampling instant) or until min(t_f* + `extra_time`, t_max). A row
whose reference cannot be solved fails alone (`FlightStatus.BAD_INPUT`). Landing, crash and
the lowest altitude are read at the sampling instants (every 0.1 s).
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import ArrayLike, Float

from ..models import Quadrotor
from ..ocp import AbstractOptimalControlProblem
from ._closed_loop import Flights, FlightStatus
from ._mpc import MPC, default_weights, reference_from_costates


@eqx.filter_jit
def _flight_batch(mpc: MPC, x0, times, states, costates, end_time, n_steps: int):
    refs = jax.vmap(lambda t, x, lam: reference_from_costates(mpc.model, t, x, lam))(times, states, costates)
    return jax.vmap(lambda x, r, te: mpc.closed_loop(x, r, n_steps, te))(x0, refs, end_time)


def fly_mpc(
    x0: Float[ArrayLike, "B 12"],
    *,
    plant: AbstractOptimalControlProblem | None = None,
    model: Quadrotor | None = None,
    t_max: float = 60.0,
    landing_tolerance: float = 0.05,
    floor: float = -0.05,
    extra_time: float = 5.0,
    batch_size: int = 64,
    solve_fn=None,
) -> Flights:
    """Fly the MPC from every row of x0 and return its `Flights` (no saved paths: K = 0).

    **Arguments:**
    - `x0` (B, 12): initial states.
    - `plant`: the simulated system (default: the controller's `model`).
    - `model`: what the MPC and its reference are computed for (default `Quadrotor()`).
    - `t_max`, `landing_tolerance`, `floor`: as `ClosedLoopSimulator`'s.
    - `extra_time`: the MPC runs until t_f* + this at most (it lags its reference a little).
    - `batch_size`: rows per compiled MPC batch (the last batch is padded).
    - `solve_fn`: the optimal solver for the references (default `landing_jax.solve`).

    **Returns:** `Flights`; `min_z` and the crash check at the 0.1 s sampling instants.
    """
    if solve_fn is None:
        from ..pipeline import solve as solve_fn
    model = Quadrotor() if model is None else model
    mpc = MPC(model, default_weights(), landing_tolerance=landing_tolerance, plant=plant)
    x0 = np.asarray(x0, dtype=np.float64).reshape(-1, 12)
    rows = x0.shape[0]
    reference = solve_fn(x0)
    ok = np.asarray(reference.success, bool)
    tf = np.asarray(reference.tf)
    end_time = np.minimum(np.where(ok, tf, 0.0) + extra_time, t_max)
    n_steps = int(np.ceil(end_time[ok].max() / mpc.dt - 1e-9)) if ok.any() else 1
    out = {k: np.full(rows, np.nan) for k in ("t_end", "landing_error", "cost", "min_z")}
    status = np.full(rows, int(FlightStatus.BAD_INPUT))
    x_end = np.full((rows, 12), np.nan)
    good = np.flatnonzero(ok)
    for start in range(0, good.size, batch_size):
        idx = good[start:start + batch_size]
        pad = np.concatenate([idx, np.repeat(idx[-1:], batch_size - idx.size)])
        loop = _flight_batch(mpc, jnp.asarray(x0[pad]), jnp.asarray(np.asarray(reference.t)[pad]),
                             jnp.asarray(np.asarray(reference.x)[pad]), jnp.asarray(np.asarray(reference.lam)[pad]),
                             jnp.asarray(end_time[pad]), n_steps)
        states = np.asarray(loop.states)[: idx.size]
        times = np.asarray(loop.times)[: idx.size]
        landed = np.asarray(loop.landed)[: idx.size]
        t_stop = np.asarray(loop.landing_time)[: idx.size]
        # the states after the stop repeat the final state; the lowest altitude up to the stop
        during = times <= t_stop[:, None] + 1e-12
        z = np.where(during, states[..., 2], np.inf)
        min_z = np.min(z, axis=1)
        finite = np.all(np.isfinite(states), axis=(1, 2))
        crashed = min_z < floor
        diverged = ~finite | np.any(np.abs(np.where(during, states[..., 7], 0.0)) > 1.4, axis=1)
        status[idx] = np.select([diverged, crashed, landed], [FlightStatus.DIVERGED, FlightStatus.CRASHED,
                                                              FlightStatus.LANDED], FlightStatus.TIMEOUT)
        out["t_end"][idx] = t_stop
        out["landing_error"][idx] = np.asarray(loop.landing_error)[: idx.size]
        out["cost"][idx] = np.asarray(loop.cost)[: idx.size]
        out["min_z"][idx] = min_z
        x_end[idx] = states[:, -1]
    return Flights(x0=jnp.asarray(x0), landed=jnp.asarray(status == FlightStatus.LANDED), status=jnp.asarray(status),
                   t_end=jnp.asarray(out["t_end"]), landing_error=jnp.asarray(out["landing_error"]),
                   cost=jnp.asarray(out["cost"]), min_z=jnp.asarray(out["min_z"]), x_end=jnp.asarray(x_end),
                   times=jnp.zeros((0,)), states=jnp.zeros((rows, 0, 12)),
                   controller_state=jnp.zeros((rows, 0)))
