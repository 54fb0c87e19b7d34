"""Value-function feedback (paper section 5): value networks, their training, the closed loop.

The data here are synthetic (a known quadratic value function and its gradient), so the tests
need neither a dataset nor the reference solutions. The closed loop is checked where its answer
is known exactly: a linear "value" V(x) = w . x gives a constant costate, hence (for the
quadrotor, whose u* depends on the costate only) a constant control, the paper's closed form
u* = u_d - (A^T lambda_v / m + B^T J^-1 lambda_w) / 2, a running cost that is constant in time
(so the closed-loop cost is t_f L(u)), and a trajectory that an independent integrator
reproduces."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from landing_jax.control import (
    ValueClosedLoop,
    ValueFeedback,
    costate_scale,
    make_value_network,
    train_value_network,
    value_network_losses,
)
from landing_jax.models import Quadrotor
from landing_jax.models.quadrotor import sample_initial_states

N = 12


def _quadratic_pairs(rng: np.random.Generator, n: int):
    """n random states with V(x) = x^T P x / 2 + c . x and lambda = P x + c (P SPD)."""
    a = rng.normal(size=(N, N)) / np.sqrt(N)
    p, c = a @ a.T + 0.5 * np.eye(N), rng.normal(size=N)
    x = rng.normal(size=(n, N)) * np.linspace(0.5, 3.0, N)  # unequal scales, like the quadrotor's
    return x, 0.5 * np.einsum("ki,ij,kj->k", x, p, x) + x @ c, x @ p + c


@pytest.fixture(scope="module")
def trained():
    """Networks trained on 96 pairs with and without the costate term, and 256 held-out pairs."""
    rng = np.random.default_rng(0)
    x, v, lam = _quadratic_pairs(rng, 96 + 256)
    train, test = slice(0, 96), slice(96, None)
    init = make_value_network(x[train], v[train], key=jax.random.key(0), width=32, depth=2)
    kwargs = dict(key=jax.random.key(1), epochs=150, batch_size=32, learning_rate=1e-2)
    nets = {
        mu: train_value_network(init, x[train], v[train], lam[train], gradient_weight=mu, **kwargs)
        for mu in (0.0, 1.0)
    }
    scale = costate_scale(lam[train])
    return init, nets, (x[test], v[test], lam[test]), scale


def test_training_reduces_both_loss_terms(trained):
    _, nets, _, _ = trained
    net, history = nets[1.0]
    assert history.value_loss.shape == history.gradient_loss.shape == (150,)
    assert float(history.value_loss[-1]) < 0.1 * float(history.value_loss[0])
    assert float(history.gradient_loss[-1]) < 0.1 * float(history.gradient_loss[0])


def test_costate_term_gives_better_held_out_costates(trained):
    init, nets, (x, v, lam), scale = trained
    _, g_init = value_network_losses(init, x, v, lam, scale)
    _, g_value_only = value_network_losses(nets[0.0][0], x, v, lam, scale)
    v_both, g_both = value_network_losses(nets[1.0][0], x, v, lam, scale)
    assert float(g_both) < 0.5 * float(g_value_only)
    assert float(g_both) < 0.2 * float(g_init)
    assert float(v_both) < 0.2  # values still fitted (normalised mse; 1 = predicting the mean)


def test_training_fits_the_network_but_not_its_normalisation(trained):
    init, nets, _, _ = trained
    net = nets[1.0][0]
    for field in ("x_mean", "x_scale", "v_mean", "v_scale"):
        np.testing.assert_array_equal(getattr(net, field), getattr(init, field))
    assert not np.allclose(net.mlp.layers[0].weight, init.mlp.layers[0].weight)


def test_gradient_is_the_derivative_of_the_network(trained):
    net = trained[1][1.0][0]
    x = jnp.asarray(np.random.default_rng(3).normal(size=N))
    e = jnp.eye(N)[4]
    fd = (net(x + 1e-6 * e) - net(x - 1e-6 * e)) / 2e-6
    np.testing.assert_allclose(net.gradient(x)[4], fd, rtol=1e-6)


# ---- closed loop -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def linear_feedback():
    """ValueFeedback of V(x) = w . x + b (constant costate w), and the hover-like start state."""
    linear = eqx.nn.Linear(N, "scalar", key=jax.random.key(2), dtype=jnp.float64)
    model = Quadrotor()
    x0 = jnp.zeros(N).at[2].set(20.0).at[6].set(0.1).at[3].set(0.3)
    return ValueFeedback(model, linear, n_save=41), x0


def test_linear_value_gives_the_closed_form_control_and_cost(linear_feedback):
    feedback, x0 = linear_feedback
    model, w = feedback.model, np.asarray(feedback.value.weight).reshape(-1)
    m, inertia = float(model.mass), np.asarray(model.inertia)
    # the paper: u* = u_d - (A^T lambda_v / m + B^T J^-1 lambda_w) / 2, A = e_z, B = I
    u_expected = np.array([m * model.gravity - w[5] / (2 * m), *(-w[9:12] / (2 * inertia))])
    loop = eqx.filter_jit(feedback.closed_loop)(x0, 3.0)
    np.testing.assert_allclose(loop.controls, np.tile(u_expected, (41, 1)), rtol=1e-12, atol=1e-12)
    l_const = 1.0 + np.sum((u_expected - np.array([m * model.gravity, 0, 0, 0])) ** 2)
    np.testing.assert_allclose(loop.cost, 3.0 * l_const, rtol=1e-9)

    # the state: an independent integration of x' = f(x, u) with that constant control
    f = jax.jit(lambda x: model.dynamics(x, jnp.asarray(u_expected)))
    ivp = solve_ivp(lambda t, x: np.asarray(f(jnp.asarray(x))), (0.0, 3.0), np.asarray(x0),
                    t_eval=np.linspace(0.0, 3.0, 41), rtol=1e-10, atol=1e-12, method="DOP853")
    np.testing.assert_allclose(loop.times, ivp.t, rtol=1e-14)
    np.testing.assert_allclose(loop.states, ivp.y.T, rtol=1e-6, atol=1e-6)
    x_end = np.asarray(loop.states[-1])
    g = np.concatenate([x_end[:6], x_end[6:8], x_end[9:12]])
    np.testing.assert_allclose(loop.landing_error, np.linalg.norm(g), rtol=1e-12)
    np.testing.assert_allclose(loop.pad_distance, np.linalg.norm(x_end[:3]), rtol=1e-12)
    np.testing.assert_allclose(loop.min_altitude, ivp.y[2].min(), rtol=1e-6)
    assert bool(loop.success) and float(loop.final_time) == 3.0


@pytest.fixture(scope="module")
def batch_run():
    """A small untrained ValueNetwork's closed loops from 3 states of S0, batched and one by one."""
    rng = np.random.default_rng(4)
    x, v, _ = _quadratic_pairs(rng, 64)
    net = make_value_network(x, np.abs(v), key=jax.random.key(5), width=8, depth=1)
    feedback = ValueFeedback(Quadrotor(), net, n_save=21)
    x0 = sample_initial_states(jax.random.key(6), 3)
    tf = jnp.array([1.0, 1.5, 2.0])
    batched = eqx.filter_jit(lambda fb, x0, tf: jax.vmap(fb.closed_loop)(x0, tf))(feedback, x0, tf)
    single = eqx.filter_jit(lambda fb, x0, tf: fb.closed_loop(x0, tf))
    one_by_one = [single(feedback, x0[i], tf[i]) for i in range(3)]
    return feedback, x0, tf, batched, one_by_one


def test_batched_closed_loop_is_finite_and_shaped_as_documented(batch_run):
    _, x0, tf, loop, _ = batch_run
    assert isinstance(loop, ValueClosedLoop)
    shapes = dict(times=(3, 21), states=(3, 21, 12), controls=(3, 21, 4), cost=(3,),
                  landing_error=(3,), pad_distance=(3,), min_altitude=(3,), final_time=(3,),
                  success=(3,))
    for field, shape in shapes.items():
        assert getattr(loop, field).shape == shape, field
        assert np.all(np.isfinite(np.asarray(getattr(loop, field)))), field
    assert np.all(np.asarray(loop.success))
    np.testing.assert_allclose(loop.states[:, 0], x0, rtol=0, atol=0)
    np.testing.assert_allclose(loop.times[:, -1], tf, rtol=1e-15)
    # the running cost is at least 1, so the cost is at least t_f
    assert np.all(np.asarray(loop.cost) >= np.asarray(tf))


def test_batched_closed_loop_equals_per_path(batch_run):
    _, _, _, batched, one_by_one = batch_run
    for i, loop in enumerate(one_by_one):
        for field in ("times", "states", "controls", "cost", "landing_error", "final_time"):
            np.testing.assert_allclose(getattr(batched, field)[i], getattr(loop, field),
                                       rtol=1e-9, atol=1e-9, err_msg=field)


def test_initial_guess_is_state_and_network_costate_on_unit_interval(batch_run):
    feedback, _, tf, loop, _ = batch_run
    tau, y, p = jax.vmap(feedback.initial_guess)(loop)
    assert tau.shape == (3, 21) and y.shape == (3, 21, 24) and p.shape == (3, 1)
    np.testing.assert_allclose(tau[:, 0], 0.0, atol=0)
    np.testing.assert_allclose(tau[:, -1], 1.0, rtol=1e-15)
    assert np.all(np.diff(np.asarray(tau), axis=1) > 0)
    np.testing.assert_allclose(p[:, 0], tf)
    np.testing.assert_allclose(y[..., :12], loop.states)
    lam = jax.vmap(jax.vmap(feedback.value.gradient))(loop.states)
    np.testing.assert_allclose(y[..., 12:], lam, rtol=1e-12)
