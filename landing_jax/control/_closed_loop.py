"""Closed-loop flights under any state feedback u = pi(x), batched, jit-compiled, with diffrax.

A flight integrates x' = f(x, pi(x)) together with the paper's running cost c' = L(x, pi(x))
(Tsit5, adaptive steps) from x0 until the first of these events (a feedback with a state of its
own, an `AbstractDynamicFeedback`, has that state integrated alongside):

- **landed**: |g(x)|_2 = `landing_tolerance` (a downcrossing, located by a root find on the
  dense output), g the BVP's own terminal constraint (for the quadrotor p = v = w = 0,
  phi = theta = 0, yaw free);
- **crashed**: the altitude z = x[2] crosses `floor` downwards (the model has no ground, so a
  flight that misses the pad would fly on through it);
- **diverged**: |theta| > `max_pitch` (the model is singular at pi/2), or a non-finite state or
  control (then the state is frozen, so that the event fires at once and other rows go on);
- or `t_max` (a timeout).

Landing is decided by the simulation alone: a row lands when the landing event fires before
any other, so z >= `floor` held all along. A row whose x0 is already within the tolerance
lands at t = 0. Rows with a non-finite x0 or |theta0| > `max_pitch` fail alone (status
`BAD_INPUT`): they are replaced by a harmless state before the solve and masked after it.
"""

import enum

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from ..ocp import AbstractOptimalControlProblem
from ._dynamic import as_dynamic


class FlightStatus(enum.IntEnum):
    """How a closed-loop flight ended. The integer values are stable (they are saved in files)."""

    LANDED = 0
    TIMEOUT = 1
    CRASHED = 2
    DIVERGED = 3
    BAD_INPUT = 4
    STEP_LIMIT = 5

    @property
    def message(self) -> str:
        return _MESSAGES[self]


_MESSAGES = {
    FlightStatus.LANDED: "landed: |g(x)| reached the landing tolerance, altitude above the floor all along",
    FlightStatus.TIMEOUT: "did not land before t_max",
    FlightStatus.CRASHED: "went below the floor (the landing plane minus the allowance) before landing",
    FlightStatus.DIVERGED: "diverged: |theta| above the limit, or a non-finite state or control",
    FlightStatus.BAD_INPUT: "bad initial state (non-finite, or |theta| above the limit)",
    FlightStatus.STEP_LIMIT: "the integrator hit its step limit",
}


def flight_messages(status) -> np.ndarray:
    """Return the readable reason for each `FlightStatus` code in `status` (any shape)."""
    codes = np.asarray(status)
    return np.vectorize(lambda c: f"{FlightStatus(int(c)).name}: {FlightStatus(int(c)).message}",
                        otypes=[str])(codes)


class Flights(eqx.Module):
    """A batch of closed-loop flights, rows in input order.

    **Fields:**
    - `x0` (B, n): the initial states as given.
    - `landed` (B,): whether the landing event came first, before `t_max`.
    - `status` (B,): a `FlightStatus` code per row.
    - `t_end` (B,): when the flight stopped (the landing time of a landed row; t_max after a
      timeout; NaN for a bad input).
    - `landing_error` (B,): |g(x(t_end))|_2 (the landing tolerance for a landed row, up to the
      root find's accuracy).
    - `cost` (B,): the paper's cost, the integral of L(x, u) over [0, t_end].
    - `min_z` (B,): the lowest altitude at x0 and the integrator's step ends up to t_end (the
      floor itself when the crash event stopped the flight).
    - `x_end` (B, n): the state at t_end.
    - `times` (K,), `states` (B, K, n): the path at `n_save` uniform times on [0, t_max]
      (K = 0 unless asked for; inf after t_end, as diffrax fills them).
    - `controller_state` (B, p): a dynamic feedback's own state at t_end (p = 0 for a state
      feedback u = pi(x); NaN for a bad input).
    """

    x0: Float[Array, "B n"]
    landed: Bool[Array, " B"]
    status: Int[Array, " B"]
    t_end: Float[Array, " B"]
    landing_error: Float[Array, " B"]
    cost: Float[Array, " B"]
    min_z: Float[Array, " B"]
    x_end: Float[Array, "B n"]
    times: Float[Array, " K"]
    states: Float[Array, "B K n"]
    controller_state: Float[Array, "B p"]

    @property
    def t_land(self) -> Float[Array, " B"]:
        """The landing time, NaN where the row did not land."""
        return jnp.where(self.landed, self.t_end, jnp.nan)


class ClosedLoopSimulator(eqx.Module):
    """Flies a feedback on a plant: `simulator(policy, x0)` returns `Flights`.

    **Fields:**
    - `plant`: the optimal control problem whose dynamics f, running cost L and terminal
      constraint g are simulated (e.g. `Quadrotor(mass=2.2)` for a heavier plant than the one
      the controller was made for).
    - `t_max`: the time limit [s] (60).
    - `landing_tolerance`: landed once |g(x)|_2 <= this (0.05).
    - `floor`: crashed once z < this [m] (-0.05).
    - `max_pitch`: diverged once |theta| > this [rad] (1.4).
    - `altitude_index`, `pitch_index`: where z and theta sit in the state (2 and 7 for the
      quadrotor; `pitch_index` None for a model without a singular attitude).
    - `rtol`, `atol`: diffrax's PID step-size controller (Tsit5).
    - `max_steps`: the integrator's step limit per flight.
    - `n_save`: states saved at this many uniform times on [0, t_max] (0: none).
    """

    plant: AbstractOptimalControlProblem
    t_max: float = eqx.field(static=True, default=60.0)
    landing_tolerance: float = eqx.field(static=True, default=0.05)
    floor: float = eqx.field(static=True, default=-0.05)
    max_pitch: float = eqx.field(static=True, default=1.4)
    altitude_index: int = eqx.field(static=True, default=2)
    pitch_index: int | None = eqx.field(static=True, default=7)
    rtol: float = eqx.field(static=True, default=1e-7)
    atol: float = eqx.field(static=True, default=1e-9)
    max_steps: int = eqx.field(static=True, default=8192)
    n_save: int = eqx.field(static=True, default=0)

    def _bad(self, x: Float[Array, " n"]) -> Bool[Array, ""]:
        bad = ~jnp.all(jnp.isfinite(x))
        if self.pitch_index is not None:
            bad = bad | (jnp.abs(x[self.pitch_index]) > self.max_pitch)
        return bad

    def _fly_one(self, policy, x0: Float[Array, " n"]):
        plant = self.plant
        n = plant.n_state
        bad_input = self._bad(x0)
        # a harmless stand-in (hover 10 m up) so that a bad row costs the batch nothing
        safe = jnp.zeros_like(x0).at[self.altitude_index].set(10.0)
        x0 = jnp.where(bad_input, safe, x0)
        controller = as_dynamic(policy)
        s0 = controller.init(x0)

        def control(y):
            x, s = y[:n], y[n + 1:]
            u = controller.control(x, s)
            ok = jnp.all(jnp.isfinite(u)) & jnp.all(jnp.isfinite(s)) & ~self._bad(x)
            return jnp.where(ok, u, plant.reference_control(x)), ok

        def rhs(t, y, args):
            x, s = y[:n], y[n + 1:]
            u, ok = control(y)
            dy = jnp.concatenate([plant.dynamics(x, u), plant.running_cost(x, u)[None],
                                  controller.rate(x, s, u)])
            # frozen once diverged: the diverged event then fires at the step's end
            return jnp.where(ok, dy, 0.0)

        def landed(t, y, args, **kwargs):
            return jnp.linalg.norm(plant.terminal_constraint(y[:n])) - self.landing_tolerance

        def crashed(t, y, args, **kwargs):
            return y[self.altitude_index] - self.floor

        def diverged(t, y, args, **kwargs):
            # a non-finite control freezes the state instead (caught at the end): checking it
            # here would cost one more policy call per step
            return self._bad(y[:n])

        event = dfx.Event((landed, crashed, diverged), root_finder=optx.Newton(1e-10, 1e-10),
                          direction=(False, False, None))
        subs = [dfx.SubSaveAt(t1=True), dfx.SubSaveAt(steps=True, fn=lambda t, y, args: y[self.altitude_index])]
        if self.n_save:
            times = jnp.linspace(0.0, self.t_max, self.n_save, dtype=x0.dtype)
            subs.append(dfx.SubSaveAt(ts=times, fn=lambda t, y, args: y[:n]))
        sol = dfx.diffeqsolve(
            dfx.ODETerm(rhs), dfx.Tsit5(), 0.0, self.t_max, None, jnp.concatenate([x0, jnp.zeros((1,), x0.dtype), s0]),
            saveat=dfx.SaveAt(subs=subs),
            stepsize_controller=dfx.PIDController(rtol=self.rtol, atol=self.atol),
            event=event, max_steps=self.max_steps, throw=False,
        )
        y_end = sol.ys[0][-1]
        x_end, cost, t_end = y_end[:n], y_end[n], sol.ts[0][-1]
        z0 = x0[self.altitude_index]
        min_z = jnp.minimum(z0, jnp.min(jnp.where(jnp.isfinite(sol.ys[1]), sol.ys[1], jnp.inf)))
        error = jnp.linalg.norm(plant.terminal_constraint(x_end))
        fired_land, fired_crash, fired_diverge = sol.event_mask
        fired_diverge = fired_diverge | ~control(y_end)[1]
        at_start = jnp.linalg.norm(plant.terminal_constraint(x0)) <= self.landing_tolerance
        ok_run = (sol.result == dfx.RESULTS.successful) | (sol.result == dfx.RESULTS.event_occurred)
        status = jnp.select(
            [bad_input, at_start, ~ok_run, fired_diverge, fired_crash, fired_land],
            [FlightStatus.BAD_INPUT, FlightStatus.LANDED, FlightStatus.STEP_LIMIT, FlightStatus.DIVERGED,
             FlightStatus.CRASHED, FlightStatus.LANDED],
            FlightStatus.TIMEOUT,
        )
        nan = jnp.full((), jnp.nan, x0.dtype)
        t_end = jnp.where(bad_input, nan, jnp.where(at_start, 0.0, t_end))
        cost = jnp.where(bad_input, nan, jnp.where(at_start, 0.0, cost))
        x_end = jnp.where(bad_input, jnp.nan, jnp.where(at_start, x0, x_end))
        error = jnp.where(bad_input, nan, jnp.where(at_start, jnp.linalg.norm(plant.terminal_constraint(x0)),
                                                    error))
        min_z = jnp.where(bad_input, nan, jnp.where(at_start, z0, min_z))
        states = sol.ys[2] if self.n_save else jnp.zeros((0, n), x0.dtype)
        states = jnp.where(bad_input, jnp.nan, states)
        s_end = jnp.where(bad_input, jnp.nan, jnp.where(at_start, s0, y_end[n + 1:]))
        return status, t_end, error, cost, min_z, x_end, states, s_end

    @eqx.filter_jit
    def _fly(self, policy, x0):
        return jax.vmap(self._fly_one, in_axes=(None, 0))(policy, x0)

    def __call__(self, policy, x0: Float[ArrayLike, "B n"]) -> Flights:
        """Fly `policy` from every row of x0.

        **Arguments:**
        - `policy`: the feedback, a callable x (n,) -> u (m,), or an `AbstractDynamicFeedback`
          (a controller with a state of its own, integrated with the plant's); an `eqx.Module`
          (e.g. a `LearnedFeedback`) is traced with its arrays as inputs, so another policy of
          the same structure reuses the compiled program.
        - `x0`: the initial states, (B, n) or (n,) (then B = 1).

        **Returns:** `Flights` with B rows in input order.
        """
        x0 = jnp.asarray(x0, dtype=float)
        if x0.ndim == 1:
            x0 = x0[None]
        if x0.ndim != 2 or x0.shape[1] != self.plant.n_state:
            raise ValueError(f"x0 must have shape (B, {self.plant.n_state}), got {x0.shape}")
        status, t_end, error, cost, min_z, x_end, states, s_end = self._fly(policy, x0)
        times = (jnp.linspace(0.0, self.t_max, self.n_save, dtype=x0.dtype) if self.n_save
                 else jnp.zeros((0,), x0.dtype))
        return Flights(x0=x0, landed=status == FlightStatus.LANDED, status=status, t_end=t_end,
                       landing_error=error, cost=cost, min_z=min_z, x_end=x_end, times=times, states=states,
                       controller_state=s_end)


def fly(policy, x0: Float[ArrayLike, "B n"], plant: AbstractOptimalControlProblem, **options) -> Flights:
    """Return the `Flights` of `policy` from x0 on `plant`: `ClosedLoopSimulator(plant, **options)(policy, x0)`."""
    return ClosedLoopSimulator(plant, **options)(policy, x0)
