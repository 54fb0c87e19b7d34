"""Updating the masked rows of a batch only: `update_rows` computes those rows and no others,
and a Newton method that refreshes only the rows that ask for a new Jacobian gives the answers
of the one that computes the whole batch and keeps the old factors elsewhere."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from helpers import DampedPendulum

from landing_jax._chunked import update_rows
from landing_jax.bvp import CollocationSolver, LapackStaircase
from landing_jax.continuation import AdaptiveMarch, adaptive_march
from landing_jax.ocp import PontryaginBVP


def test_update_rows_replaces_the_masked_rows_and_computes_no_others():
    computed = []

    def fn(a):
        jax.debug.callback(lambda v: computed.append(float(v)), a[0])
        return 2.0 * a, -jnp.ones((), jnp.int32)

    mask = jnp.asarray([0, 1, 1, 0, 0, 1, 0, 1, 1, 0, 0], bool)
    args = jnp.arange(33.0).reshape(11, 3)
    old = (jnp.zeros((11, 3)), jnp.arange(11, dtype=jnp.int32))
    new, flag = jax.jit(lambda m, o, a: update_rows(fn, 4, m, o, a))(mask, old, args)
    jax.effects_barrier()
    m = np.asarray(mask)
    np.testing.assert_array_equal(np.asarray(new), np.where(m[:, None], 2.0 * np.asarray(args), 0.0))
    np.testing.assert_array_equal(np.asarray(flag), np.where(m, -1, np.arange(11)))
    # 5 masked rows: two chunks of 4, so 8 rows computed (the masked ones and 3 that are
    # dropped), not 11; none masked: none computed.
    assert len(computed) == 8 and {3 * r for r in np.flatnonzero(m)} <= set(computed)
    computed.clear()
    jax.block_until_ready(jax.jit(lambda m, o, a: update_rows(fn, 4, m, o, a))(mask & False, old, args))
    jax.effects_barrier()
    assert computed == []


def test_refreshing_only_the_rows_that_ask_gives_the_whole_batch_answers():
    """An adaptive march of a nonlinear problem (rows need different numbers of trials and
    Jacobians): the same trials, iterations and solutions with the refreshes and line-search
    substitutions computed for the asking rows only, 3 at a time, as with the whole batch."""
    bvp = PontryaginBVP(DampedPendulum(), free_time=False)
    x0 = jnp.asarray([[0.1, 0.0], [1.0, 0.0], [1.5, 0.5], [np.nan, 0.0], [2.0, 1.0], [-1.5, -1.0],
                      [0.5, 0.5], [-1.0, 0.3]])
    tf = jnp.full(8, 3.0)

    def run(chunk):
        solver = CollocationSolver(tol=1e-5, linear_solver=LapackStaircase(update_chunk=chunk))
        control = AdaptiveMarch(start=1e-2, max_trials=30)
        return eqx.filter_jit(lambda x0, tf: adaptive_march(solver, bvp, x0, tf, 41, control))(x0, tf)

    whole, rows = run(None), run(3)
    for name in ("reached", "steps", "iterations", "jacobians"):
        np.testing.assert_array_equal(np.asarray(getattr(rows, name)), np.asarray(getattr(whole, name)))
    ok = np.asarray(whole.reached)
    assert ok.sum() >= 5 and len(set(np.asarray(whole.iterations))) > 4
    np.testing.assert_allclose(np.asarray(rows.solution.y)[ok], np.asarray(whole.solution.y)[ok],
                               rtol=0, atol=1e-12)
