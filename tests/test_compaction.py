"""A batched loop that moves its last running rows into smaller batches gives exactly the
result of the plain masked loop, and it really does run its late trips on the smaller batch."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from helpers import DampedPendulum
from jax import lax

from landing_jax._compaction import Compaction, compacting_while_loop, compaction_sizes
from landing_jax.bvp import CollocationSolver
from landing_jax.continuation import AdaptiveMarch, adaptive_march
from landing_jax.ocp import PontryaginBVP


def _collatz(traced_batches):
    """Rows run the Collatz map until they reach 1, counting steps (a row-dependent trip count)."""

    def running(c):
        return c["n"] != 1

    def body(c):
        traced_batches.append(c["n"].shape[0])
        run = running(c)
        n = jnp.where(c["n"] % 2 == 0, c["n"] // 2, 3 * c["n"] + 1)
        return dict(n=jnp.where(run, n, c["n"]), steps=c["steps"] + run, start=c["start"])

    return running, body


def test_compacting_loop_equals_the_plain_masked_loop_and_runs_late_trips_on_small_batches():
    start = jnp.arange(1, 33)
    state = dict(n=start, steps=jnp.zeros(32, jnp.int32), start=start)
    traced = []
    running, body = _collatz(traced)
    plain = jax.jit(lambda s: lax.while_loop(lambda c: jnp.any(running(c)), body, s))(state)
    compacted = jax.jit(lambda s: compacting_while_loop(running, body, s, (8, 2)))(state)
    for key in state:
        np.testing.assert_array_equal(np.asarray(compacted[key]), np.asarray(plain[key]))
    # 27 takes 111 steps, most rows far fewer: the late trips ran on batches of 8 and 2.
    assert np.asarray(plain["steps"])[26] == 111
    assert sorted(set(traced)) == [2, 8, 32]


def test_compaction_sizes_skip_batches_too_small_to_be_worth_a_loop():
    assert compaction_sizes(128, (0.25, 0.0625), 8) == (32, 8)
    assert compaction_sizes(64, (0.25, 0.0625), 8) == (16,)
    assert compaction_sizes(16, (0.25,), 8) == ()


def test_compacted_newton_and_march_give_the_plain_solutions():
    # A nonlinear problem, so that paths need different numbers of trials and iterations.
    bvp = PontryaginBVP(DampedPendulum(), free_time=False)
    x0 = jnp.asarray([[0.1, 0.0], [1.0, 0.0], [1.5, 0.5], [np.nan, 0.0], [2.0, 1.0], [-1.5, -1.0],
                      [0.5, 0.5], [-1.0, 0.3]])
    tf = jnp.full(8, 3.0)

    def run(fractions):
        solver = CollocationSolver(tol=1e-5, compaction=Compaction(fractions, 1))
        control = AdaptiveMarch(start=1e-2, max_trials=30, compaction=Compaction(fractions, 1))
        return eqx.filter_jit(lambda x0, tf: adaptive_march(solver, bvp, x0, tf, 41, control))(x0, tf)

    plain, compacted = run(()), run((0.5,))  # 8 rows -> 4 (-> 2 in Newton)
    np.testing.assert_array_equal(np.asarray(compacted.reached), np.asarray(plain.reached))
    np.testing.assert_array_equal(np.asarray(compacted.steps), np.asarray(plain.steps))
    np.testing.assert_array_equal(np.asarray(compacted.iterations), np.asarray(plain.iterations))
    ok = np.asarray(plain.reached)
    # Paths of different lengths (trials 1 to about 18, iterations 0 to about 100): the late
    # trials ran on a sub-batch of 4, the late Newton iterations on sub-batches of 4 and 2.
    assert ok.sum() >= 5 and len(set(np.asarray(plain.steps))) > 2
    assert len(set(np.asarray(plain.iterations))) > 4
    np.testing.assert_allclose(np.asarray(compacted.solution.y)[ok], np.asarray(plain.solution.y)[ok],
                               rtol=1e-12, atol=1e-12)
