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


def lq_policy(x):
    """The exact feedback where |y| < 5; a dive straight down at 1 m/s beyond y = -5; no control
    beyond y = 5 (one policy, so that one compiled program serves every LQ test)."""
    dive, rest = jnp.array([0.0, 0.0, -1.0]), jnp.zeros(3)
    return jnp.where(x[1] > 5.0, rest, jnp.where(x[1] < -5.0, dive, lq_optimal_feedback(x)))


EXACT_X0 = np.array([[1.0, -2.0, 3.0], [0.5, 0.5, 0.2], [3.0, 0.0, 0.5]])
AT_PAD, DIVE, REST = [0.01, 0.0, 0.02], [0.0, -6.0, 1.0], [0.0, 6.0, 1.0]
T_MAX = 7.0


@pytest.fixture(scope="module")
def lq_flights():
    """Flights of `lq_policy`: the three exact rows, one within the tolerance, a dive, a rest."""
    simulator = ClosedLoopSimulator(LQ, pitch_index=None, t_max=T_MAX, n_save=36)
    return simulator(lq_policy, np.concatenate([EXACT_X0, [AT_PAD, DIVE, REST]]))


def exact_landing(x0, tol):
    """(landing time, cost) of the optimal path from x0 stopped where |x| = tol: by the principle
    of optimality, t_f and V of x0 less those of the point at distance tol on the same ray."""
    x_tol = x0 / np.linalg.norm(x0) * tol
    tf, tf_tol = LQ.exact_free_final_time(x0), LQ.exact_free_final_time(x_tol)
    return tf - tf_tol, LQ.exact_cost(x0, tf) - LQ.exact_cost(x_tol, tf_tol)


def test_the_exact_optimal_feedback_lands_at_the_optimal_time_with_the_optimal_cost(lq_flights):
    flights = lq_flights
    assert np.all(flights.landed[:3])
    for i in range(3):
        t_land, cost = exact_landing(EXACT_X0[i], 0.05)
        assert float(flights.t_land[i]) == pytest.approx(t_land, rel=1e-6)
        assert float(flights.cost[i]) == pytest.approx(cost, rel=1e-6)
    # the event is located on the tolerance itself, not at a step's end
    np.testing.assert_allclose(flights.landing_error[:3], 0.05, rtol=1e-8)
    # on a straight path to the pad the lowest altitude is the last one
    np.testing.assert_allclose(flights.min_z[:3], flights.x_end[:3, 2], rtol=1e-6)


def test_a_state_already_within_the_tolerance_lands_at_time_zero(lq_flights):
    assert lq_flights.landed[3] and lq_flights.t_end[3] == 0.0 and lq_flights.cost[3] == 0.0


def test_crossing_the_floor_is_a_crash_located_on_the_floor(lq_flights):
    assert lq_flights.status[4] == FlightStatus.CRASHED and not lq_flights.landed[4]
    assert float(lq_flights.t_end[4]) == pytest.approx(1.05, rel=1e-8)  # from z = 1 down to -0.05
    assert float(lq_flights.min_z[4]) == pytest.approx(-0.05, abs=1e-8)


def test_a_flight_that_never_lands_times_out_with_the_cost_of_the_whole_time(lq_flights):
    assert lq_flights.status[5] == FlightStatus.TIMEOUT and not lq_flights.landed[5]
    assert float(lq_flights.t_end[5]) == pytest.approx(T_MAX)
    assert float(lq_flights.cost[5]) == pytest.approx(T_MAX * (1 + LQ.weight * 37.0), rel=1e-10)
    assert np.isnan(lq_flights.t_land[5])


def test_saved_states_follow_the_flight_and_stop_after_it(lq_flights):
    states = np.asarray(lq_flights.states[0])
    assert states.shape == (36, 3)
    np.testing.assert_allclose(states[0], EXACT_X0[0])
    after = np.asarray(lq_flights.times) > float(lq_flights.t_end[0])
    assert after.any() and np.all(~np.isfinite(states[after])) and np.all(np.isfinite(states[~after]))


MODEL = Quadrotor()
LQR = hover_lqr(MODEL)


def quad_policy(x):
    """Hover thrust (the model's) beyond x = 5 m east, NaN between 1 and 5 m east, the hover LQR
    elsewhere (one policy, so that one compiled program serves every quadrotor test)."""
    return jnp.where(x[0] > 5.0, MODEL.hover_control(), jnp.where(x[0] > 1.0, jnp.nan, LQR(x)))


GOOD = np.array([[0.3, -0.2, 0.5, 0.0, 0.1, 0.0, 0.05, -0.05, 1.0, 0.0, 0.0, 0.0],
                 [-0.2, 0.1, 0.8, 0.1, 0.0, -0.1, 0.0, 0.05, -2.0, 0.0, 0.0, 0.0]])


def test_bad_rows_fail_alone_and_leave_the_others_unchanged():
    nan_row = GOOD[0].copy()
    nan_row[4] = np.nan
    tilted = GOOD[0].copy()
    tilted[7] = 1.5  # beyond the pitch limit: the model is singular at pi/2
    nan_policy = np.zeros(12)
    nan_policy[0], nan_policy[2] = 3.0, 0.5  # where the policy returns NaN
    simulator = ClosedLoopSimulator(MODEL)
    batch = simulator(quad_policy, np.stack([GOOD[0], nan_row, tilted, GOOD[1], nan_policy]))
    alone = simulator(quad_policy, np.stack([GOOD[0], GOOD[0], GOOD[1], GOOD[1], GOOD[1]]))
    assert list(batch.status) == [FlightStatus.LANDED, FlightStatus.BAD_INPUT, FlightStatus.BAD_INPUT,
                                  FlightStatus.LANDED, FlightStatus.DIVERGED]
    np.testing.assert_allclose(batch.cost[np.array([0, 3])], alone.cost[np.array([0, 3])], rtol=1e-12)
    assert np.isnan(batch.cost[1]) and np.isnan(batch.cost[2])
    assert np.all(batch.min_z[np.array([0, 3])] >= -0.05)


def test_hover_thrust_on_a_heavier_plant_sinks_at_the_known_rate():
    """The plant is 10% heavier than the model whose hover thrust is applied: it falls with
    T / m_plant - g, so it crosses the floor at a time known in closed form."""
    x0 = np.zeros((5, 12))
    x0[:, 0], x0[:, 2] = 6.0, 1.0
    flights = ClosedLoopSimulator(Quadrotor(mass=2.2))(quad_policy, x0)
    accel = 2.0 * 9.81 / 2.2 - 9.81
    assert flights.status[0] == FlightStatus.CRASHED
    assert float(flights.t_end[0]) == pytest.approx(np.sqrt(2 * 1.05 / -accel), rel=1e-7)
    # the plant's own running cost: u - u_d with u_d its own hover thrust
    t = float(flights.t_end[0])
    assert float(flights.cost[0]) == pytest.approx(t * (1 + (2.0 * 9.81 - 2.2 * 9.81) ** 2), rel=1e-7)
