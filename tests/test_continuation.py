"""Space marching, fixed-schedule and adaptive, on the analytic LQ landing problem: the march
reaches x0 and ends on the exact fixed-time solution; the adaptive march takes fewer trials
on easy paths than the fixed schedule's steps and stops a path that cannot be solved."""

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from helpers import lq_problem

from landing_jax.bvp import CollocationSolver
from landing_jax.continuation import AdaptiveMarch, adaptive_march, geometric_schedule, space_march
from landing_jax.ocp import PontryaginBVP

X0 = np.array([[1.5, -0.8], [40.0, 25.0], [0.3, 0.1]])
TF = 2.0


def _check_exact(result, x0):
    model = lq_problem()
    sol = result.solution
    for b in range(x0.shape[0]):
        x, lam = model.exact_solution(x0[b], TF, np.asarray(sol.tau[b]) * TF)
        np.testing.assert_allclose(np.asarray(sol.y[b]), np.concatenate([x, lam], 1),
                                   atol=2e-4 * (1 + np.abs(x0[b]).max()))


def test_geometric_march_reaches_x0_on_the_exact_solution():
    bvp = PontryaginBVP(lq_problem(), free_time=False)
    run = eqx.filter_jit(lambda x0, tf: space_march(CollocationSolver(tol=1e-5), bvp, x0, tf,
                                                    geometric_schedule(8, 1e-2), 41))
    result = run(jnp.asarray(X0), jnp.full(3, TF))
    assert np.asarray(result.reached).all()
    np.testing.assert_array_equal(np.asarray(result.steps), 8)
    np.testing.assert_array_equal(np.asarray(result.failed_step), -1)
    _check_exact(result, X0)


def test_adaptive_march_grows_its_steps_and_stops_a_hopeless_path():
    bvp = PontryaginBVP(lq_problem(), free_time=False)
    x0 = np.concatenate([X0, [[np.nan, 1.0]]])
    control = AdaptiveMarch(start=1e-2, max_trials=30)
    run = eqx.filter_jit(lambda x0, tf: adaptive_march(CollocationSolver(tol=1e-5), bvp, x0, tf, 41,
                                                       control))
    result = run(jnp.asarray(x0), jnp.full(4, TF))
    reached = np.asarray(result.reached)
    assert reached[:3].all() and not reached[3]
    # Every step of a linear problem converges fast, so the ratio grows 1.3, 1.48, 1.8, 2.4,
    # 3.7, 4 (cap): from s = 1e-2 the march takes 7 trials, where a fixed ratio of 1.3 would
    # take 18 steps.
    np.testing.assert_array_equal(np.asarray(result.steps)[:3], 7)
    assert np.asarray(result.failed_step)[3] >= 0
    _check_exact(result, x0[:3])
