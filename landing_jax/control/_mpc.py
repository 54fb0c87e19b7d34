"""Nonlinear model predictive control that tracks an optimal landing (the paper's section 4).

At each sampling instant t_k = k dt the controller solves a tracking problem over the prediction
horizon [t_k, t_k + H dt]: H piecewise-constant controls, the prediction integrated by RK4, and a
weighted least-squares residual against the reference (x_ref(t), u_ref(t)), minimised by
Gauss-Newton (optimistix) from the previous solution shifted by one step. Only the first
control is applied, for dt, to the true dynamics integrated by diffrax (Tsit5, adaptive); the
whole closed loop is one `lax.scan`, so it jit-compiles and vmaps over a batch of paths.
"""

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import optimistix as optx
from jaxtyping import Array, Bool, Float, Int

from ..ocp import AbstractOptimalControlProblem, PontryaginSystem


class TrackingReference(eqx.Module):
    """A reference trajectory (x_ref(t), u_ref(t)) on [0, t_f], held at rest after t_f.

    Between the N nodes the state and control are cubic Hermite interpolants (fourth order
    accurate, from the values and time derivatives at the nodes). For t > t_f the reference is the
    final state with the hold control (hover: the landed quadrotor at rest).

    **Fields:**
    - `times` (N,): increasing node times, `times[-1]` = t_f.
    - `states`, `state_rates` (N, n): x_ref and dx_ref/dt at the nodes.
    - `controls`, `control_rates` (N, m): u_ref and du_ref/dt at the nodes.
    - `hold_control` (m,): u_ref for t > t_f.
    """

    times: Float[Array, " N"]
    states: Float[Array, "N n"]
    state_rates: Float[Array, "N n"]
    controls: Float[Array, "N m"]
    control_rates: Float[Array, "N m"]
    hold_control: Float[Array, " m"]

    @property
    def final_time(self) -> Float[Array, ""]:
        return self.times[-1]

    def __call__(self, t: Float[Array, ""]) -> tuple[Float[Array, " n"], Float[Array, " m"]]:
        """Return (x_ref(t), u_ref(t)), shapes (n,) and (m,)."""
        times = self.times
        i = jnp.clip(jnp.searchsorted(times, t, side="right") - 1, 0, times.shape[0] - 2)
        h = times[i + 1] - times[i]
        s = jnp.clip((t - times[i]) / h, 0.0, 1.0)
        h00 = 2 * s**3 - 3 * s**2 + 1
        h10 = s**3 - 2 * s**2 + s
        h01 = -2 * s**3 + 3 * s**2
        h11 = s**3 - s**2

        def hermite(values, rates):
            left = h00 * values[i] + h10 * h * rates[i]
            return left + h01 * values[i + 1] + h11 * h * rates[i + 1]

        after = t > times[-1]
        x = jnp.where(after, self.states[-1], hermite(self.states, self.state_rates))
        u = jnp.where(after, self.hold_control, hermite(self.controls, self.control_rates))
        return x, u


def reference_from_costates(
    model: AbstractOptimalControlProblem,
    times: Float[Array, " N"],
    states: Float[Array, "N n"],
    costates: Float[Array, "N n"],
) -> TrackingReference:
    """Return the `TrackingReference` of an extremal sampled at `times` (state and costate).

    The control is u*(x, lambda) of Pontryagin's principle, and the node rates are the canonical
    equations x' = f(x, u*), lambda' = -dH/dx (so du*/dt = d/dt u*(x(t), lambda(t)) by a JVP).
    The hold control after t_f is the model's reference control (for the quadrotor, hover).
    vmap it over a batch of paths.
    """
    system = PontryaginSystem(model)
    n = model.n_state

    def node(x, lam):
        y = jnp.concatenate([x, lam])
        y_dot = system.canonical_rhs(y)
        u, u_dot = jax.jvp(system.optimal_control, (x, lam), (y_dot[:n], y_dot[n:]))
        return y_dot[:n], u, u_dot

    state_rates, controls, control_rates = jax.vmap(node)(states, costates)
    hold = model.reference_control(states[-1])
    return TrackingReference(times, states, state_rates, controls, control_rates, hold)


class MPCWeights(eqx.Module):
    """Diagonal weights of the horizon tracking objective (t_j = t_0 + j dt)

        1/2 [sum_{j=1..H} |x_j - x_ref(t_j)|^2_Q + |x_H - x_ref(t_H)|^2_Qf
             + sum_{j=0..H-1} |u_j - u_ref(t_j)|^2_R].

    **Fields:** `state` Q (n,), `terminal` Qf (n,) (added at the horizon's end), `control` R (m,).
    """

    state: Float[Array, " n"]
    terminal: Float[Array, " n"]
    control: Float[Array, " m"]


def default_weights() -> MPCWeights:
    """Return the tracking weights used by default for the quadrotor, `MPCWeights` with n=12, m=4.

    Position and the two tilt angles (phi, theta) are what the landing must get right, and a tilt
    error becomes a position error within a second (tilt -> lateral acceleration g theta), so
    they get 10; velocities and body rates 1 (they follow from the former); yaw 1 (free at
    landing). Control deviation from u_ref gets R = 1, the same weight as the paper's running cost
    puts on u - u_d (Q_u = I): it keeps the controller close to the optimal feedforward and avoids
    aggressive corrections that the true cost would punish. The horizon end gets 10 Q (a cheap
    terminal cost that stands in for the cost to go beyond 1.8 s).
    """
    q = jnp.array([10.0, 10.0, 10.0, 1.0, 1.0, 1.0, 10.0, 10.0, 1.0, 1.0, 1.0, 1.0])
    return MPCWeights(state=q, terminal=10.0 * q, control=jnp.ones(4))


class HorizonSolution(eqx.Module):
    """The solution of one horizon problem.

    **Fields:** `controls` (H, m); `objective` (): the tracking objective there;
    `num_steps` (): optimiser iterations; `result`: optimistix's `RESULTS`.
    """

    controls: Float[Array, "H m"]
    objective: Float[Array, ""]
    num_steps: Int[Array, ""]
    result: optx.RESULTS


class ClosedLoop(eqx.Module):
    """One closed-loop MPC run (add a leading batch axis B under vmap).

    The run stops when it has landed, at the first sampling time where |g(x)| <= the MPC's
    `landing_tolerance`, or at t_end; later steps of the scan have zero length.

    **Fields:**
    - `times` (K+1,): times of `states`, t_k = k dt until the run stops, then constant.
    - `states` (K+1, n): closed-loop state at `times`; `states[-1]` is the final state.
    - `controls` (K, m): the control held on [t_k, t_k+1) (meaningless once stopped).
    - `cost` (): the paper's total cost (its eq. 2) of the closed loop: the integral of
      L(x, u) = 1 + |u - u_d|^2 from 0 to `landing_time` (integrated along with the state).
    - `landing_time` (): when it landed, or t_end if it did not (then `landed` is False).
    - `landed` (): whether |g(x)| <= `landing_tolerance` was reached by t_end.
    - `landing_error` (): |g(x_final)|_2, the distance of the final state to the terminal set
      (p = v = w = 0, phi = theta = 0).
    - `objective_warm`, `objective` (K,): horizon objective at the warm start and after the solve.
    - `num_steps` (K,): optimiser iterations per horizon.
    """

    times: Float[Array, " K+1"]
    states: Float[Array, "K+1 n"]
    controls: Float[Array, "K m"]
    cost: Float[Array, ""]
    landing_time: Float[Array, ""]
    landed: Bool[Array, ""]
    landing_error: Float[Array, ""]
    objective_warm: Float[Array, " K"]
    objective: Float[Array, " K"]
    num_steps: Int[Array, " K"]


class MPC(eqx.Module):
    """Nonlinear MPC tracking a reference, with the paper's horizon (1.8 s = 18 x 0.1 s).

    **Fields:**
    - `model`: the optimal control problem (dynamics f, running cost L, terminal constraint g).
    - `weights`: the `MPCWeights` of the tracking objective.
    - `horizon` H: number of control intervals in the prediction horizon (18).
    - `dt`: sampling time = length of a control interval (0.1 s).
    - `rk4_substeps`: RK4 steps per interval in the prediction.
    - `solver`: the optimistix least-squares solver of the horizon problem (default Gauss-Newton
      on the normal equations by Cholesky: J^T J is positive definite because every control has
      a weight; lineax's QR is ~50x slower on CPU for these 300 x 72 Jacobians).
    - `max_steps`: the solver's iteration cap.
    - `track_control`: penalise u - u_ref (True: state and control tracking, the optimal
      control as feedforward) or u - u_d (False: state tracking only, the control regularised
      towards hover as in the paper's running cost).
    - `sim_rtol`, `sim_atol`: tolerances of the diffrax simulation of the true system.
    - `landing_tolerance`: the closed loop has landed (and stops) once |g(x)|_2 <= this
      (1e-2: centimetre and centiradian level; the MPC does not hit g = 0 exactly).
    - `plant`: the system the closed loop flies (its dynamics and running cost), when it is not
      the `model` the controller predicts with (default None: the model itself), e.g. a heavier
      quadrotor for a robustness test.
    """

    model: AbstractOptimalControlProblem
    weights: MPCWeights
    horizon: int = eqx.field(static=True, default=18)
    dt: float = eqx.field(static=True, default=0.1)
    rk4_substeps: int = eqx.field(static=True, default=2)
    solver: optx.AbstractLeastSquaresSolver = optx.GaussNewton(
        rtol=1e-6, atol=1e-9, linear_solver=lx.Normal(lx.Cholesky())
    )
    max_steps: int = eqx.field(static=True, default=20)
    track_control: bool = eqx.field(static=True, default=True)
    sim_rtol: float = eqx.field(static=True, default=1e-8)
    sim_atol: float = eqx.field(static=True, default=1e-8)
    landing_tolerance: float = eqx.field(static=True, default=1e-2)
    plant: AbstractOptimalControlProblem | None = None

    def predict(
        self, x0: Float[Array, " n"], controls: Float[Array, "H m"]
    ) -> Float[Array, "H+1 n"]:
        """Return the predicted states at t_0, ..., t_H (RK4), shape (H+1, n)."""
        h = self.dt / self.rk4_substeps
        f = self.model.dynamics

        def interval(x, u):
            def rk4(x, _):
                k1 = f(x, u)
                k2 = f(x + 0.5 * h * k1, u)
                k3 = f(x + 0.5 * h * k2, u)
                k4 = f(x + h * k3, u)
                return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4), None

            x, _ = jax.lax.scan(rk4, x, None, length=self.rk4_substeps, unroll=True)
            return x, x

        _, xs = jax.lax.scan(interval, x0, controls)
        return jnp.concatenate([x0[None], xs])

    def _horizon_reference(self, reference: TrackingReference, t0: Float[Array, ""]):
        times = t0 + self.dt * jnp.arange(self.horizon + 1)
        return jax.vmap(reference)(times)

    def residual(self, controls: Float[Array, "H m"], args) -> tuple[Float[Array, "H n"], ...]:
        """Return the weighted tracking residuals (state (H, n), terminal (n,), control (H, m));
        the objective is half their squared norm. `args` = (x0, x_ref (H+1, n), u_ref (H+1, m))."""
        x0, x_ref, u_ref = args
        w = self.weights
        dx = self.predict(x0, controls)[1:] - x_ref[1:]
        u_target = u_ref[:-1] if self.track_control else self.model.reference_control(x0)
        return (
            jnp.sqrt(w.state) * dx,
            jnp.sqrt(w.terminal) * dx[-1],
            jnp.sqrt(w.control) * (controls - u_target),
        )

    def objective(self, controls, x0, reference: TrackingReference, t0) -> Float[Array, ""]:
        """Return the horizon tracking objective (a scalar) of `controls` (H, m) from x0 at t0."""
        x_ref, u_ref = self._horizon_reference(reference, t0)
        r = self.residual(controls, (x0, x_ref, u_ref))
        return 0.5 * sum(jnp.sum(ri**2) for ri in r)

    def solve_horizon(
        self,
        x0: Float[Array, " n"],
        reference: TrackingReference,
        t0: Float[Array, ""],
        warm_start: Float[Array, "H m"],
    ) -> HorizonSolution:
        """Return the `HorizonSolution` minimising the tracking objective from x0 at time t0."""
        x_ref, u_ref = self._horizon_reference(reference, t0)
        args = (x0, x_ref, u_ref)
        sol = optx.least_squares(
            self.residual, self.solver, warm_start, args, max_steps=self.max_steps, throw=False
        )
        r = self.residual(sol.value, args)
        objective = 0.5 * sum(jnp.sum(ri**2) for ri in r)
        return HorizonSolution(sol.value, objective, sol.stats["num_steps"], sol.result)

    def simulate(
        self, x: Float[Array, " n"], u: Float[Array, " m"], duration: Float[Array, ""]
    ) -> tuple[Float[Array, " n"], Float[Array, ""]]:
        """Return (x(duration), integral of L(x, u) over it): the true system (`plant`, default
        the model) from x with u held for `duration` >= 0 (0 allowed), by diffrax Tsit5 with
        adaptive steps."""
        plant = self.model if self.plant is None else self.plant
        f, cost = plant.dynamics, plant.running_cost

        def rhs(s, y, args):
            # time rescaled to s in [0, 1], so a zero-length step is a trivial solve
            return duration * jnp.append(f(y[:-1], u), cost(y[:-1], u))

        sol = dfx.diffeqsolve(
            dfx.ODETerm(rhs),
            dfx.Tsit5(),
            0.0,
            1.0,
            0.25,
            jnp.append(x, 0.0),
            stepsize_controller=dfx.PIDController(rtol=self.sim_rtol, atol=self.sim_atol),
            max_steps=256,
            throw=False,
        )
        y = sol.ys[-1]
        return y[:-1], y[-1]

    def closed_loop(
        self,
        x0: Float[Array, " n"],
        reference: TrackingReference,
        n_steps: int,
        end_time: float | Float[Array, ""] | None = None,
    ) -> ClosedLoop:
        """Return the `ClosedLoop` from x0 at t = 0 tracking `reference` until it lands or until
        t_end = min(`end_time`, n_steps dt); `end_time` defaults to t_f + 5 s (t_f: the
        reference's; the MPC lags the reference a little, and after t_f tracks its final state).

        `n_steps` is static (the scan length): choose n_steps >= end_time / dt. Paths of
        different t_f share one scan under vmap (a stopped path takes zero-length steps).
        """
        end_time = reference.final_time + 5.0 if end_time is None else end_time
        t_end = jnp.minimum(jnp.asarray(end_time, x0.dtype), n_steps * self.dt)
        warm0 = jax.vmap(reference)(self.dt * jnp.arange(self.horizon))[1]
        g = self.model.terminal_constraint

        def step(carry, k):
            x, t_sim, cost, landed, warm = carry
            t = k * self.dt
            warm_objective = self.objective(warm, x, reference, t)
            hsol = self.solve_horizon(x, reference, t, warm)
            u = hsol.controls[0]
            duration = jnp.where(landed, 0.0, jnp.clip(t_end - t, 0.0, self.dt))
            x_next, dcost = self.simulate(x, u, duration)
            landed = landed | (jnp.linalg.norm(g(x_next)) <= self.landing_tolerance)
            # warm start: shift by one interval, the new last control is the reference's there
            u_new = reference(t + self.dt * self.horizon)[1]
            warm_next = jnp.concatenate([hsol.controls[1:], u_new[None]])
            t_sim = t_sim + duration
            out = (x_next, t_sim, u, warm_objective, hsol.objective, hsol.num_steps)
            return (x_next, t_sim, cost + dcost, landed, warm_next), out

        zero = jnp.zeros((), x0.dtype)
        init = (x0, zero, zero, jnp.array(False), warm0)
        (x_end, t_stop, cost, landed, _), (xs, ts, us, obj_warm, obj, steps) = jax.lax.scan(
            step, init, jnp.arange(n_steps)
        )
        times = jnp.concatenate([zero[None], ts])
        states = jnp.concatenate([x0[None], xs])
        error = jnp.linalg.norm(g(x_end))
        return ClosedLoop(
            times, states, us, cost, t_stop, landed, error, obj_warm, obj, steps
        )
