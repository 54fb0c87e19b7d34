"""A learned feedback's closed loop as an initial guess (t, x, lambda) for the landing solver.

Flying the feedback from x0 until it lands gives a path close to the optimal one (the measured
cost ratios are in docs/control.md). With a costate network (`output="costate"`) the costate
along the path is the network's lambda(x(t)), so the guess has every unknown of the free-time
BVP: the mesh t (tau = t / t_f), the state, the costate, and t_f = the landing time. A control
network gives the path but no costate (NaN).
"""

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import ArrayLike, Float

from ..models import Quadrotor
from ._closed_loop import ClosedLoopSimulator
from ._network import LearnedFeedback


def closed_loop_guess(
    controller: LearnedFeedback,
    x0: Float[ArrayLike, "B 12"],
    *,
    n_times: int = 100,
    plant: Quadrotor | None = None,
    resolution: float = 0.05,
    t_max: float = 60.0,
    **options,
) -> dict[str, np.ndarray]:
    """Return the closed loop of `controller` from each row of x0 on n_times uniform times.

    **Arguments:**
    - `controller`: a `LearnedFeedback` (a costate network gives the costates too).
    - `x0` (B, 12): initial states.
    - `n_times`: samples per path, uniform on [0, t_land].
    - `plant`: the simulated quadrotor (default `Quadrotor()`).
    - `resolution`: the flight is saved every this many seconds [s], then interpolated
      linearly onto the uniform times (a cubic would be finer; the solver refines anyway).
    - `t_max`: the flights' time limit [s].
    - `options`: for `ClosedLoopSimulator` (e.g. a looser `rtol`: a guess needs no accuracy).

    **Returns:** a dict of NumPy arrays: `t` (B, n_times), `x` (B, n_times, 12), `lam`
    (B, n_times, 12) (NaN for a control network), `tf` (B,) the landing time and `landed` (B,);
    the rows that did not land have NaN paths.
    """
    simulator = ClosedLoopSimulator(Quadrotor() if plant is None else plant, t_max=t_max,
                                    n_save=int(round(t_max / resolution)) + 1, **options)
    flights = simulator(controller, x0)
    landed = np.asarray(flights.landed)
    t_land = np.asarray(flights.t_end)
    times, states = np.asarray(flights.times), np.asarray(flights.states)
    b = states.shape[0]
    t = np.full((b, n_times), np.nan)
    x = np.full((b, n_times, 12), np.nan)
    for i in np.flatnonzero(landed & (t_land > 0)):
        t[i] = np.linspace(0.0, t_land[i], n_times)
        keep = times < t_land[i]
        # the saved grid up to the landing, and the landing state itself
        grid = np.append(times[keep], t_land[i])
        path = np.concatenate([states[i, keep], np.asarray(flights.x_end[i])[None]])
        x[i] = np.stack([np.interp(t[i], grid, path[:, j]) for j in range(12)], axis=-1)
    lam = np.full_like(x, np.nan)
    if controller.output == "costate":
        good = np.isfinite(x).all(axis=(1, 2))
        if good.any():
            lam[good] = np.asarray(jax.vmap(jax.vmap(controller.costate))(jnp.asarray(x[good])))
    return {"t": t, "x": x, "lam": lam, "tf": np.where(landed, t_land, np.nan), "landed": landed}
