"""Every batched loop of the library is one shape, init / step / terminate, run by one driver:
`iterate` steps each row until it terminates, a step leaves the terminated rows alone, and so
stepping by hand, the plain loop and the compacted loop all give the same answer."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from helpers import DampedPendulum, linear_state_guess, uniform_mesh

from landing_jax._compaction import Compaction
from landing_jax._iterative import AbstractBatchedIteration, iterate
from landing_jax.bvp import ChordNewton, CollocationSolver
from landing_jax.continuation import AdaptiveMarch, WarmMarch
from landing_jax.ocp import LandingArgs, PontryaginBVP


class _HeronSquareRoot(AbstractBatchedIteration):
    """sqrt(a) by Heron's iteration, per row, to a relative tolerance: rows need different
    numbers of steps."""

    rtol: float = 1e-12

    def init(self, problem, a):
        return dict(a=a, x=jnp.maximum(a, 1.0), steps=jnp.zeros(a.shape, jnp.int32))

    def step(self, problem, s):
        run = ~self.terminate(problem, s)
        x = 0.5 * (s["x"] + s["a"] / s["x"])
        return dict(a=s["a"], x=jnp.where(run, x, s["x"]), steps=s["steps"] + run)

    def terminate(self, problem, s):
        return jnp.abs(s["x"] ** 2 - s["a"]) <= self.rtol * s["a"]


def test_iterate_steps_every_row_until_it_terminates_with_or_without_compaction():
    method = _HeronSquareRoot()
    a = jnp.asarray([1.0, 2.0, 1e-6, 1e6, 9.0, 1e12, 0.5, 3.0])
    plain = jax.jit(lambda a: iterate(method, None, method.init(None, a)))(a)
    compacted = jax.jit(lambda a: iterate(method, None, method.init(None, a), (4, 2)))(a)
    for key in plain:
        np.testing.assert_array_equal(np.asarray(compacted[key]), np.asarray(plain[key]))
    np.testing.assert_allclose(np.asarray(plain["x"]), np.sqrt(np.asarray(a)), rtol=1e-12)
    assert len(set(np.asarray(plain["steps"]).tolist())) > 3  # rows of different lengths
    assert np.all(np.asarray(method.terminate(None, plain)))


def test_the_library_loops_are_init_step_terminate_methods():
    for method in (CollocationSolver(), CollocationSolver().newton, WarmMarch(), AdaptiveMarch()):
        assert isinstance(method, AbstractBatchedIteration)
    # One Newton configuration, held by the solver (not rebuilt from its options).
    solver = CollocationSolver(tol=1e-4, newton=ChordNewton(max_iterations=7))
    assert isinstance(solver.newton, ChordNewton) and solver.newton is solver.newton
    assert solver.newton.max_iterations == 7 and solver.problem(None).tol == 1e-4


def test_a_newton_step_leaves_terminated_rows_unchanged_so_stepping_by_hand_equals_the_loop():
    bvp = PontryaginBVP(DampedPendulum(), free_time=False)
    x0 = np.asarray([[0.1, 0.0], [1.0, 0.0], [1.5, 0.5], [np.nan, 0.0], [2.0, 1.0], [-1.5, -1.0],
                     [0.5, 0.5], [-1.0, 0.3]])
    batch, n_nodes = x0.shape[0], 21
    tau = uniform_mesh(batch, n_nodes)
    y = jnp.asarray(np.stack([linear_state_guess(x, np.zeros(2), np.asarray(tau[0])) for x in x0]))
    p = jnp.zeros((batch, 0))
    args = LandingArgs(jnp.asarray(x0), jnp.full(batch, 3.0))
    solver = CollocationSolver(tol=1e-5, compaction=Compaction((0.5,), 1))
    newton, problem = solver.newton, solver.problem(bvp)
    shapes = jax.eval_shape(lambda: jax.vmap(problem.linear.factor, in_axes=(None, 0, 0, 0, 0, 0, None))(
        bvp, tau, y, p, args, newton.residual(bvp, tau, y, p, args), False))
    lu = jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)
    active, refresh = jnp.ones(batch, bool), jnp.ones(batch, bool)

    init = eqx.filter_jit(lambda: newton.init(problem, tau, y, p, args, active, lu, refresh))
    step = eqx.filter_jit(lambda s: newton.step(problem, s))
    state = init()
    for _ in range(newton.max_iterations + 1):
        done = np.asarray(newton.terminate(problem, state))
        if done.all():
            break
        new = step(state)
        for leaf_old, leaf_new in zip(jax.tree_util.tree_leaves(state), jax.tree_util.tree_leaves(new)):
            np.testing.assert_array_equal(np.asarray(leaf_new)[done], np.asarray(leaf_old)[done])
        state = new
    assert np.all(np.asarray(newton.terminate(problem, state)))

    looped = eqx.filter_jit(lambda: newton.run(problem, tau, y, p, args, active, lu, refresh, sizes=(4, 2)))()
    np.testing.assert_array_equal(np.asarray(looped.status), np.asarray(state.status))
    np.testing.assert_array_equal(np.asarray(looped.iterations), np.asarray(state.iterations))
    ok = np.isfinite(x0[:, 0])
    np.testing.assert_allclose(np.asarray(looped.y)[ok], np.asarray(state.y)[ok], rtol=1e-12, atol=1e-12)
    assert len(set(np.asarray(state.iterations).tolist())) > 2  # rows took different numbers of steps
