"""The learned feedback (`landing_jax.control.LearnedFeedback`): yaw symmetry, fitting, files,
the sampling loop's pieces and the `closed-loop` command line."""

import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from landing_jax.control import (
    DEFAULT_CONTROLLER_PATH,
    LearnedFeedback,
    costate_turned_back,
    default_controller,
    features,
    fit_feedback,
    load_controller,
    make_feedback_network,
    save_controller,
    training_targets,
    turned_to_zero_yaw,
)
from landing_jax.control._sampling import choose_visited_states
from landing_jax.models import Quadrotor, sample_initial_states

MODEL = Quadrotor()


def random_states(n, seed=0):
    x = np.array(sample_initial_states(jax.random.key(seed), n))
    x[:, 9:] = np.random.default_rng(seed).uniform(-0.3, 0.3, (n, 3))  # nonzero rates too
    return x


@pytest.fixture(scope="module")
def networks():
    x = random_states(64)
    nets = {}
    for output, p in (("control", 4), ("costate", 12)):
        targets = np.random.default_rng(1).normal(size=(64, p))
        nets[output] = make_feedback_network(x, targets, key=jax.random.key(2), output=output, width=16, depth=2)
    return nets


def test_turning_to_zero_yaw_is_the_models_own_symmetry():
    x = random_states(16)
    lam = np.random.default_rng(3).normal(size=(16, 12))
    turned_x, turned_lam = MODEL.rotated_about_vertical(jnp.asarray(x), jnp.asarray(lam), -jnp.asarray(x[:, 8]))
    np.testing.assert_allclose(turned_to_zero_yaw(x), turned_x, atol=1e-12)
    np.testing.assert_allclose(turned_to_zero_yaw(x)[:, 8], 0.0)
    np.testing.assert_allclose(costate_turned_back(turned_lam, x[:, 8]), lam, atol=1e-12)


@pytest.mark.parametrize("output", ["control", "costate"])
def test_the_network_never_sees_the_yaw(networks, output):
    """Turning the Earth axes about the vertical changes neither the features nor the control,
    and a costate network's costate turns with the axes."""
    net = networks[output]
    x = jnp.asarray(random_states(8))
    angle = jnp.linspace(-3.0, 3.0, 8)
    turned, _ = MODEL.rotated_about_vertical(x, jnp.zeros_like(x), angle)
    np.testing.assert_allclose(features(turned), features(x), atol=1e-12)
    np.testing.assert_allclose(jax.vmap(net)(turned), jax.vmap(net)(x), atol=1e-10)
    if output == "costate":
        lam = jax.vmap(net.costate)(x)
        _, lam_turned = MODEL.rotated_about_vertical(x, lam, angle)
        np.testing.assert_allclose(jax.vmap(net.costate)(turned), lam_turned, atol=1e-10)


def test_a_costate_networks_control_is_the_hamiltonian_minimiser(networks):
    from landing_jax.ocp import PontryaginSystem

    net = networks["costate"]
    x = jnp.asarray(random_states(4))
    expected = jax.vmap(PontryaginSystem(MODEL).optimal_control)(x, jax.vmap(net.costate)(x))
    np.testing.assert_allclose(jax.vmap(net)(x), expected, atol=1e-10)


def test_costate_targets_are_turned_to_zero_yaw():
    x = random_states(5)
    lam = np.random.default_rng(4).normal(size=(5, 12))
    targets = training_targets({"x": x, "costate": lam, "control": np.zeros((5, 4))}, "costate")
    np.testing.assert_allclose(costate_turned_back(targets, x[:, 8]), lam, atol=1e-12)


def test_fitting_reaches_a_smooth_target():
    """A small network fits the hover LQR's control (a linear map of the turned state) far
    better than its untrained start."""
    from landing_jax.control import feedback_loss, hover_lqr

    lqr = hover_lqr(MODEL)
    x = jnp.asarray(random_states(256, seed=5)) * 0.1
    u = jax.vmap(lqr)(x)
    net = make_feedback_network(x, u, key=jax.random.key(0), width=32, depth=2)
    before = float(feedback_loss(net, x, u))
    net, history = fit_feedback(net, x, u, key=jax.random.key(1), epochs=40, batch_size=64)
    assert float(history.train[-1]) < 0.02 * before
    assert float(feedback_loss(net, x, u)) == pytest.approx(float(history.train[-1]), rel=1.0)


def test_the_terminal_regulator_takes_over_near_the_pad(networks):
    from landing_jax.control import hover_lqr, with_terminal_regulator

    net = with_terminal_regulator(networks["control"], (0.1, 0.2))
    lqr = hover_lqr(MODEL)
    near = jnp.zeros(12).at[2].set(0.05).at[8].set(1.0)  # |g| = 0.05
    far = jnp.zeros(12).at[2].set(0.5)
    between = jnp.zeros(12).at[2].set(0.15)
    np.testing.assert_allclose(net(near), lqr(near), atol=1e-12)
    np.testing.assert_allclose(net(far), net.network_control(far), atol=1e-12)
    halfway = 0.5 * (lqr(between) + net.network_control(between))  # the smoothstep is 1/2 midway
    np.testing.assert_allclose(net(between), halfway, atol=1e-12)
    assert with_terminal_regulator(net, None).terminal is None


def test_a_saved_controller_loads_equal(networks, tmp_path):
    from landing_jax.control import with_terminal_regulator

    for net in [*networks.values(), with_terminal_regulator(networks["costate"], (0.1, 0.3))]:
        path = save_controller(tmp_path / "c.eqx", net)
        loaded = load_controller(path)
        assert isinstance(loaded, LearnedFeedback) and loaded.output == net.output
        x = jnp.asarray(random_states(4))
        np.testing.assert_array_equal(jax.vmap(loaded)(x), jax.vmap(net)(x))


def test_a_saved_controller_loads_without_running_its_constructor(networks, tmp_path, monkeypatch):
    # As the t_f network (tests/test_tf_predictor.py): the shipped controller's load ran 24
    # eager JAX operations, each compiled on its first use in a process.
    from jax._src import dispatch

    from landing_jax.control import with_terminal_regulator

    path = save_controller(tmp_path / "c.eqx", with_terminal_regulator(networks["costate"], (0.1, 0.3)))
    calls, apply = [], dispatch.apply_primitive
    monkeypatch.setattr(dispatch, "apply_primitive", lambda prim, *a, **k: calls.append(prim) or apply(prim, *a, **k))
    load_controller(path)
    assert len(calls) <= 1, calls  # equinox's own type probe, jnp.array(0)


def test_a_corrupt_controller_file_is_an_error_naming_it(networks, tmp_path):
    path = save_controller(tmp_path / "c.eqx", networks["control"])
    path.write_bytes(path.read_bytes()[:-10])
    with pytest.raises(ValueError, match="c.eqx"):
        load_controller(path)


def test_the_shipped_controller_loads_and_lands_a_state():
    from landing_jax.control import ClosedLoopSimulator

    assert DEFAULT_CONTROLLER_PATH.exists()
    controller = default_controller()
    x0 = np.array([[3.0, -2.0, 20.0, 0.1, 0.0, -0.2, 0.1, -0.1, 0.5, 0.0, 0.0, 0.0]])
    assert bool(ClosedLoopSimulator(MODEL)(controller, x0).landed[0])


def test_visited_states_come_from_the_flights_and_late_ones_from_their_end():
    times = np.linspace(0.0, 10.0, 101)
    states = np.broadcast_to(times[None, :, None], (3, 101, 12)).copy()  # a state's entries = its time
    t_end = np.array([10.0, 5.0, 2.0])
    states[1, times > 5.0] = np.inf
    states[2, times > 2.0] = np.inf
    rng = np.random.default_rng(0)
    chosen = choose_visited_states(times, states, t_end, 300, late_share=1.0, late_window=0.2, rng=rng)
    assert chosen.shape == (300, 12) and np.all(np.isfinite(chosen))
    t = chosen[:, 0]
    assert np.all((t >= 1.6 - 0.05) & (t <= 10.0))
    assert set(np.round(t[t <= 2.0], 1)) <= {1.6, 1.7, 1.8, 1.9, 2.0}


def test_the_focus_share_of_visited_states_comes_from_the_worst_flights():
    times = np.linspace(0.0, 10.0, 11)
    states = np.broadcast_to(np.arange(3.0)[:, None, None], (3, 11, 12)).copy()  # entries = flight index
    badness = np.array([0.0, 0.0, 1.0])
    rng = np.random.default_rng(1)
    chosen = choose_visited_states(times, states, np.full(3, 10.0), 90, late_share=0.0, late_window=0.2,
                                   rng=rng, badness=badness, focus_share=0.5)
    counts = np.bincount(chosen[:, 0].astype(int), minlength=3)
    assert list(counts) == [15, 15, 60]  # 45 spread evenly over the 3 flights, 45 from the bad one


def run_cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "landing_jax", *args], capture_output=True, text=True, cwd=cwd)


def test_the_closed_loop_command_flies_the_shipped_controller(tmp_path):
    x0 = np.array([[3.0, -2.0, 20.0, 0.1, 0.0, -0.2, 0.1, -0.1, 0.5, 0.0, 0.0, 0.0],
                   [np.nan] * 12,
                   [-5.0, 4.0, 40.0, 0.0, 0.2, 0.0, -0.2, 0.3, -2.0, 0.0, 0.0, 0.0]])
    np.save(tmp_path / "x0.npy", x0)
    result = run_cli("closed-loop", "--controller", "default", "--x0", "x0.npy", "--out", "out.npz", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    with np.load(tmp_path / "out.npz") as out:
        np.testing.assert_array_equal(out["x0"], x0)
        assert list(out["landed"]) == [True, False, True]
        for key in ("t_land", "landing_error", "cost", "min_z"):
            assert out[key].shape == (3,)
        assert np.all(out["landing_error"][[0, 2]] <= 0.05 + 1e-9)
        assert np.all(out["min_z"][[0, 2]] >= -0.05)


def test_the_closed_loop_command_refuses_a_wrong_shape(tmp_path):
    np.save(tmp_path / "x0.npy", np.zeros((2, 5)))
    result = run_cli("closed-loop", "--x0", "x0.npy", "--out", "out.npz", cwd=tmp_path)
    assert result.returncode == 2 and "shape" in result.stderr
