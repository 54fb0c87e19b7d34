"""Specifications of the MPC baseline (landing_jax.control): it tracks an optimal landing.

The closed loops run on the two shortest reference paths (t_f under 9 s) and share one
compiled closed loop (one static n_steps; the end time is a traced argument).
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from landing_jax.control import MPC, ClosedLoop, default_weights, reference_from_costates
from landing_jax.models import Quadrotor

N_STEPS = 100  # 10 s: the two shortest references (t_f = 7.84, 8.57 s) and a little more
OVERTIME = 1.0  # stop at t_f + 1 s if not landed


@pytest.fixture(scope="module")
def setup(reference):
    model = Quadrotor()
    idx = np.argsort(reference["tf"])[:2]
    times = reference["tf"][idx, None] * reference["tau"][None]
    make = eqx.filter_jit(reference_from_costates)  # compiled once, for both paths
    refs = [
        make(model, *(jnp.asarray(a) for a in (t, reference["x"][i], reference["lam"][i])))
        for t, i in zip(times, idx)
    ]
    return dict(model=model, mpc=MPC(model, default_weights()), idx=idx, refs=refs)


@eqx.filter_jit
def _closed_loop(mpc, x0, ref, end_time) -> ClosedLoop:
    return mpc.closed_loop(x0, ref, N_STEPS, end_time)


@pytest.fixture(scope="module")
def full_runs(setup, reference):
    """Closed loops from the two references' initial states, to landing."""
    return [
        _closed_loop(setup["mpc"], jnp.asarray(reference["x0"][i]), ref, ref.final_time + OVERTIME)
        for i, ref in zip(setup["idx"], setup["refs"])
    ]


def _optimal_cost_on(ref, t_end, n=2001):
    """Integral of L(u_ref) over [0, t_end] by the trapezoidal rule on a fine grid."""
    t = np.linspace(0.0, t_end, n)
    u = np.asarray(eqx.filter_jit(lambda ref, t: jax.vmap(ref)(t)[1])(ref, jnp.asarray(t)))
    du = u - np.asarray(Quadrotor().hover_control())
    return float(np.trapezoid(1.0 + np.sum(du**2, axis=-1), t))


def test_reference_interpolates_nodes_obeys_dynamics_and_holds_after_tf(setup, reference):
    model, ref, i = setup["model"], setup["refs"][0], setup["idx"][0]

    @eqx.filter_jit
    def evaluate(model, ref):
        mid = 0.5 * (ref.times[1:] + ref.times[:-1])
        x_mid, u_mid = jax.vmap(ref)(mid)
        x_dot = jax.vmap(jax.jacfwd(lambda t: ref(t)[0]))(mid)
        return jax.vmap(ref)(ref.times), x_dot, jax.vmap(model.dynamics)(x_mid, u_mid)

    (x_nodes, u_nodes), x_dot, f_mid = evaluate(model, ref)
    np.testing.assert_allclose(x_nodes, reference["x"][i], atol=1e-12)
    np.testing.assert_allclose(u_nodes, ref.controls, atol=1e-12)
    # between nodes the interpolant is (to interpolation accuracy) a trajectory: x' = f(x, u)
    assert float(jnp.max(jnp.abs(x_dot - f_mid))) < 1e-3 * float(jnp.max(jnp.abs(f_mid)))
    x_after, u_after = ref(ref.final_time + 1.0)
    np.testing.assert_allclose(x_after, reference["x"][i, -1])
    np.testing.assert_allclose(u_after, model.hover_control())


def test_rk4_prediction_matches_the_simulated_true_system(setup, reference):
    mpc, ref = setup["mpc"], setup["refs"][0]
    x0 = jnp.asarray(reference["x0"][setup["idx"][0]])
    controls = jax.vmap(ref)(mpc.dt * jnp.arange(mpc.horizon))[1]

    @eqx.filter_jit
    def predicted_and_simulated(mpc, x0, controls):
        def step(x, u):
            x, _ = mpc.simulate(x, u, jnp.asarray(mpc.dt))
            return x, x

        simulated = jnp.concatenate([x0[None], jax.lax.scan(step, x0, controls)[1]])
        return mpc.predict(x0, controls), simulated

    predicted, simulated = predicted_and_simulated(mpc, x0, controls)
    assert predicted.shape == (mpc.horizon + 1, 12)
    np.testing.assert_allclose(predicted, simulated, atol=1e-5)


def test_horizon_solve_reduces_the_tracking_objective_to_a_stationary_point(setup, reference):
    mpc, ref = setup["mpc"], setup["refs"][0]
    t0 = ref.times[30]
    x0 = jnp.asarray(reference["x"][setup["idx"][0], 30]) + jnp.array([0.3, -0.2, 0.1] + [0.0] * 9)
    warm = jax.vmap(ref)(t0 + mpc.dt * jnp.arange(mpc.horizon))[1]
    warm = warm + 0.05 * jnp.asarray(np.random.default_rng(0).standard_normal(warm.shape))

    @eqx.filter_jit
    def solve(mpc, x0, ref, t0, warm):
        sol = mpc.solve_horizon(x0, ref, t0, warm)
        value_and_grad = jax.vmap(jax.value_and_grad(mpc.objective), in_axes=(0, None, None, None))
        return sol, value_and_grad(jnp.stack([warm, sol.controls]), x0, ref, t0)

    sol, ((j_warm, j_sol), (g_warm, g_sol)) = solve(mpc, x0, ref, t0, warm)
    assert sol.controls.shape == (mpc.horizon, 4)
    assert float(sol.objective) < 0.5 * float(j_warm)
    np.testing.assert_allclose(sol.objective, j_sol, rtol=1e-12)
    assert float(jnp.linalg.norm(g_sol)) < 1e-5 * float(jnp.linalg.norm(g_warm))


def test_closed_loop_outputs_are_finite_and_shaped_as_documented(full_runs):
    run = full_runs[0]
    assert run.times.shape == (N_STEPS + 1,) and run.states.shape == (N_STEPS + 1, 12)
    assert run.controls.shape == (N_STEPS, 4)
    assert run.objective.shape == run.objective_warm.shape == run.num_steps.shape == (N_STEPS,)
    for leaf in jax.tree_util.tree_leaves(run):
        assert bool(jnp.all(jnp.isfinite(leaf)))
    assert bool(jnp.all(jnp.diff(run.times) >= 0))
    assert float(run.times[-1]) == float(run.landing_time)
    # the warm-started solve never ends worse than its warm start
    assert bool(jnp.all(run.objective <= run.objective_warm * (1 + 1e-9) + 1e-12))


def test_closed_loop_from_an_optimal_start_tracks_lands_and_costs_at_least_the_optimum(
    setup, full_runs, reference
):
    for i, ref, run in zip(setup["idx"], setup["refs"], full_runs):
        x_ref = jax.vmap(ref)(run.times)[0]
        assert float(jnp.max(jnp.linalg.norm(run.states[:, :3] - x_ref[:, :3], axis=-1))) < 0.05
        assert bool(run.landed) and float(run.landing_error) <= setup["mpc"].landing_tolerance
        assert reference["tf"][i] - 0.3 < float(run.landing_time) < reference["tf"][i] + OVERTIME
        # a feasible landing cannot beat the optimum (tolerance: it lands to 1e-2 only, and the
        # reference is solved to tol 1e-3); tracking the optimal path keeps it close to it
        assert reference["cost"][i] * 0.995 < float(run.cost) < reference["cost"][i] * 1.08


def test_short_closed_loop_on_an_optimal_path_costs_what_the_optimal_path_costs(setup, reference):
    mpc, ref, i = setup["mpc"], setup["refs"][0], setup["idx"][0]
    t_end = jnp.asarray(2.0, dtype=jnp.float64)  # a strong-typed array: reuses the compiled loop
    run = _closed_loop(mpc, jnp.asarray(reference["x0"][i]), ref, t_end)
    assert not bool(run.landed) and float(run.landing_time) == pytest.approx(t_end)
    x_ref = jax.vmap(ref)(run.times)[0]
    # positions to millimetres; velocities and rates see the 0.1 s control steps
    assert float(jnp.max(jnp.abs(run.states[:, :3] - x_ref[:, :3]))) < 5e-3
    assert float(jnp.max(jnp.abs(run.states - x_ref))) < 2e-2
    optimal = _optimal_cost_on(ref, float(t_end))
    assert optimal * (1 - 2e-3) < float(run.cost) < optimal * (1 + 2e-2)


def test_batched_closed_loop_equals_per_path(setup, full_runs, reference):
    mpc, refs = setup["mpc"], setup["refs"]
    stacked = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *refs)
    x0 = jnp.asarray(reference["x0"][setup["idx"]])
    batch = eqx.filter_jit(
        lambda mpc, x0, r, te: jax.vmap(lambda x, r, te: mpc.closed_loop(x, r, N_STEPS, te))(
            x0, r, te
        )
    )(mpc, x0, stacked, stacked.times[:, -1] + OVERTIME)
    for b, run in enumerate(full_runs):
        one = jax.tree_util.tree_map(lambda a: a[b], batch)
        np.testing.assert_allclose(one.states, run.states, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(one.cost, run.cost, rtol=1e-10)
        np.testing.assert_allclose(one.landing_time, run.landing_time, rtol=1e-12)
