"""Feedbacks with a state of their own (`AbstractDynamicFeedback`), and the mass-adaptive
wrapper that makes the shipped controller land a plant heavier or lighter than its model."""

import subprocess
import sys

import jax.numpy as jnp
import numpy as np
import pytest

from landing_jax.control import (
    AbstractDynamicFeedback,
    ClosedLoopSimulator,
    MassAdaptiveFeedback,
    StaticFeedback,
    default_controller,
    hover_lqr,
)
from landing_jax.models import Quadrotor

MODEL = Quadrotor()
# two states of the kind the shipped controller lands (neither from a benchmark or the evaluation)
X0 = np.array([[3.0, -2.0, 20.0, 0.1, 0.0, -0.2, 0.1, -0.1, 0.5, 0.0, 0.0, 0.0],
               [-5.0, 4.0, 40.0, 0.0, 0.2, 0.0, -0.2, 0.3, -2.0, 0.0, 0.0, 0.0]])


class Clock(AbstractDynamicFeedback):
    """The hover LQR with a clock for a state: s' = 1, so s(t_end) must be t_end."""

    regulator: object

    def init(self, x0):
        return jnp.zeros((1,), x0.dtype)

    def control(self, x, s):
        return self.regulator(x)

    def rate(self, x, s, u):
        return jnp.ones_like(s)


def test_a_state_feedback_flies_as_a_dynamic_feedback_with_no_state():
    regulator = hover_lqr(MODEL)
    x0 = np.zeros((2, 12))
    x0[:, 2], x0[1, 0] = 2.0, 1.0
    simulator = ClosedLoopSimulator(MODEL)
    plain, wrapped = simulator(regulator, x0), simulator(StaticFeedback(regulator), x0)
    assert np.all(plain.landed)
    np.testing.assert_array_equal(plain.cost, wrapped.cost)
    np.testing.assert_array_equal(plain.t_end, wrapped.t_end)
    assert plain.controller_state.shape == (2, 0)


def test_a_controllers_own_state_is_integrated_with_the_plants():
    x0 = np.zeros((2, 12))
    x0[:, 2], x0[1, 0] = 2.0, 1.0
    flights = ClosedLoopSimulator(MODEL)(Clock(hover_lqr(MODEL)), x0)
    assert np.all(flights.landed)
    np.testing.assert_allclose(flights.controller_state[:, 0], flights.t_end, rtol=1e-9)


@pytest.fixture(scope="module")
def shipped():
    return default_controller()


def test_on_its_own_model_the_adaptive_controller_flies_the_feedbacks_own_flight(shipped):
    # the observer's error stays zero, so the estimate never moves from the model's mass; the
    # two flights differ only by the integrator's steps (its error norm sees the extra states)
    simulator = ClosedLoopSimulator(MODEL)
    plain, adaptive = simulator(shipped, X0), simulator(MassAdaptiveFeedback(shipped, MODEL), X0)
    assert np.all(plain.landed) and np.all(adaptive.landed)
    np.testing.assert_allclose(adaptive.cost, plain.cost, rtol=1e-6)
    np.testing.assert_allclose(1.0 / adaptive.controller_state[:, 1], 2.0, rtol=1e-9)


@pytest.mark.parametrize("mass", [2.2, 1.8])
def test_on_a_plant_10_percent_off_the_adaptive_controller_learns_its_mass_and_lands(shipped, mass):
    simulator = ClosedLoopSimulator(Quadrotor(mass=mass))
    plain = simulator(shipped, X0)
    adaptive_controller = MassAdaptiveFeedback(shipped, MODEL)
    adaptive = simulator(adaptive_controller, X0)
    # the state feedback alone, made for 2 kg, fails on this plant
    assert not np.any(plain.landed)
    assert np.all(adaptive.landed)
    assert np.all(adaptive.min_z >= -0.05)
    np.testing.assert_allclose(adaptive_controller.estimated_mass(adaptive.controller_state), mass, rtol=1e-3)


def test_the_closed_loop_command_flies_the_adaptive_controller_on_a_heavier_plant(tmp_path):
    np.save(tmp_path / "x0.npy", X0)
    result = subprocess.run([sys.executable, "-m", "landing_jax", "closed-loop", "--x0", "x0.npy", "--out",
                             "out.npz", "--plant-mass-scale", "1.1", "--adapt-mass"],
                            cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr
    with np.load(tmp_path / "out.npz") as out:
        assert list(out["landed"]) == [True, True]
        np.testing.assert_allclose(out["estimated_mass"], 2.2, rtol=1e-3)


def test_the_adaptive_wrapper_refuses_the_mpc(tmp_path):
    np.save(tmp_path / "x0.npy", X0[:1])
    result = subprocess.run([sys.executable, "-m", "landing_jax", "closed-loop", "--controller", "mpc", "--x0",
                             "x0.npy", "--out", "out.npz", "--adapt-mass"],
                            cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert result.returncode == 2 and "--adapt-mass" in result.stderr
