"""Closed-loop flights (`landing_jax.control.ClosedLoopSimulator`): known answers, events, bad rows."""

import jax.numpy as jnp
import numpy as np
import pytest

from landing_jax.control import ClosedLoopSimulator, FlightStatus, hover_lqr
from landing_jax.models import LQLanding, Quadrotor

LQ = LQLanding(dim=3, n_constrained=3, weight=0.5)


def lq_optimal_feedback(x):
    """The exact optimal feedback of `LQ` (free final time, every component constrained): the
    optimal path runs straight to the origin, u = -(x / |x|) sqrt(1 + q |x|^2)."""
    return -x / jnp.linalg.norm(x) * jnp.sqrt(1 + LQ.weight * jnp.dot(x, x))


def lq_simulator(**options):
    return ClosedLoopSimulator(LQ, pitch_index=None, **{"t_max": 20.0, **options})


def exact_landing(x0, tol):
    """(landing time, cost) of the optimal path from x0 stopped where |x| = tol: by the principle
    of optimality, t_f and V of x0 less those of the point at distance tol on the same ray."""
    x_tol = x0 / np.linalg.norm(x0) * tol
    tf, tf_tol = LQ.exact_free_final_time(x0), LQ.exact_free_final_time(x_tol)
    return tf - tf_tol, LQ.exact_cost(x0, tf) - LQ.exact_cost(x_tol, tf_tol)


def test_the_exact_optimal_feedback_lands_at_the_optimal_time_with_the_optimal_cost():
    x0 = np.array([[1.0, -2.0, 3.0], [0.5, 0.5, 0.2], [3.0, 0.0, 0.5]])
    flights = lq_simulator()(lq_optimal_feedback, x0)
    assert np.all(flights.landed)
    for i in range(3):
        t_land, cost = exact_landing(x0[i], 0.05)
        assert flights.t_land[i] == pytest.approx(t_land, rel=1e-6)
        assert flights.cost[i] == pytest.approx(cost, rel=1e-6)
    # the event is located on the tolerance itself, not at a step's end
    np.testing.assert_allclose(flights.landing_error, 0.05, rtol=1e-8)
    np.testing.assert_allclose(flights.min_z, np.linalg.norm(flights.x_end, axis=1) * x0[:, 2]
                               / np.linalg.norm(x0, axis=1), rtol=1e-6)


def test_a_tighter_tolerance_lands_later():
    x0 = np.array([[1.0, -2.0, 3.0]])
    loose = lq_simulator(landing_tolerance=0.05)(lq_optimal_feedback, x0)
    tight = lq_simulator(landing_tolerance=0.01)(lq_optimal_feedback, x0)
    assert tight.t_land[0] > loose.t_land[0]
    assert tight.t_land[0] == pytest.approx(exact_landing(x0[0], 0.01)[0], rel=1e-6)


def test_a_state_already_within_the_tolerance_lands_at_time_zero():
    flights = lq_simulator()(lq_optimal_feedback, np.array([[0.01, 0.0, 0.02]]))
    assert flights.landed[0] and flights.t_end[0] == 0.0 and flights.cost[0] == 0.0


def test_crossing_the_floor_is_a_crash_located_on_the_floor():
    dive = lambda x: jnp.array([0.0, 0.0, -1.0])  # straight down at 1 m/s, never near the origin
    flights = lq_simulator()(dive, np.array([[2.0, 0.0, 1.0]]))
    assert flights.status[0] == FlightStatus.CRASHED and not flights.landed[0]
    assert flights.t_end[0] == pytest.approx(1.05, rel=1e-8)  # from z = 1 to the floor z = -0.05
    assert flights.min_z[0] == pytest.approx(-0.05, abs=1e-8)


def test_a_flight_that_never_lands_times_out_with_the_cost_of_the_whole_time():
    x0 = np.array([[1.0, 1.0, 1.0]])
    flights = lq_simulator(t_max=7.0)(lambda x: jnp.zeros(3), x0)
    assert flights.status[0] == FlightStatus.TIMEOUT and not flights.landed[0]
    assert flights.t_end[0] == pytest.approx(7.0)
    assert flights.cost[0] == pytest.approx(7.0 * (1 + LQ.weight * 3.0), rel=1e-10)
    assert np.isnan(flights.t_land[0])


def test_bad_rows_fail_alone_and_leave_the_others_unchanged():
    model = Quadrotor()
    lqr = hover_lqr(model)
    good = np.array([[0.3, -0.2, 0.5, 0.0, 0.1, 0.0, 0.05, -0.05, 1.0, 0.0, 0.0, 0.0],
                     [-0.2, 0.1, 0.8, 0.1, 0.0, -0.1, 0.0, 0.05, -2.0, 0.0, 0.0, 0.0]])
    nan_row = good[0].copy()
    nan_row[4] = np.nan
    tilted = good[0].copy()
    tilted[7] = 1.5  # beyond the pitch limit: the model is singular at pi/2
    simulator = ClosedLoopSimulator(model)
    alone = simulator(lqr, good)
    batch = simulator(lqr, np.stack([good[0], nan_row, tilted, good[1]]))
    assert list(batch.status) == [FlightStatus.LANDED, FlightStatus.BAD_INPUT, FlightStatus.BAD_INPUT,
                                  FlightStatus.LANDED]
    np.testing.assert_allclose(batch.cost[np.array([0, 3])], alone.cost, rtol=1e-12)
    assert np.isnan(batch.cost[1]) and np.isnan(batch.cost[2])


def test_a_policy_that_returns_nan_diverges_alone():
    model = Quadrotor()
    lqr = hover_lqr(model)
    # NaN once the quadrotor is more than 1 m east of the pad: only the second row goes there
    policy = lambda x: jnp.where(x[0] > 1.0, jnp.nan, lqr(x))
    x0 = np.array([[0.3, -0.2, 0.5, 0.0, 0.1, 0.0, 0.05, -0.05, 1.0, 0.0, 0.0, 0.0],
                   [3.0, 0.0, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]])
    flights = ClosedLoopSimulator(model)(policy, x0)
    assert list(flights.status) == [FlightStatus.LANDED, FlightStatus.DIVERGED]


def test_hover_thrust_on_a_heavier_plant_sinks_at_the_known_rate():
    """The plant is 10% heavier than the model whose hover thrust is applied: it falls with
    (T / m_plant - g), so it crosses the floor at a time known in closed form."""
    hover = lambda x: Quadrotor().hover_control()
    plant = Quadrotor(mass=2.2)
    x0 = np.zeros((1, 12))
    x0[0, 0], x0[0, 2] = 1.0, 1.0
    flights = ClosedLoopSimulator(plant)(hover, x0)
    accel = 2.0 * 9.81 / 2.2 - 9.81
    assert flights.status[0] == FlightStatus.CRASHED
    assert flights.t_end[0] == pytest.approx(np.sqrt(2 * 1.05 / -accel), rel=1e-7)
    # the plant's own running cost: u - u_d with u_d its own hover thrust
    assert flights.cost[0] == pytest.approx(float(flights.t_end[0]) * (1 + (2.0 * 9.81 - 2.2 * 9.81) ** 2), rel=1e-7)


def test_saved_states_follow_the_flight_and_stop_after_it():
    flights = lq_simulator(n_save=41)(lq_optimal_feedback, np.array([[1.0, -2.0, 3.0]]))
    states = np.asarray(flights.states[0])
    assert states.shape == (41, 3)
    np.testing.assert_allclose(states[0], [1.0, -2.0, 3.0])
    after = np.asarray(flights.times) > float(flights.t_end[0])
    assert np.all(~np.isfinite(states[after])) and np.all(np.isfinite(states[~after]))
