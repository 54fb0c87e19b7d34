"""Independent calls run at once in host threads: the results come back in order, the calls
really overlap, an exception reaches the caller, and one worker means no thread at all; a
batch is split into concurrent sub-batches only where each keeps enough rows."""

import threading

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from landing_jax._concurrent import default_workers, map_concurrently
from landing_jax.pipeline._solve import MIN_PART_ROWS, part_count


def test_results_come_back_in_the_order_of_the_items():
    assert map_concurrently(lambda k: k * k, range(7), workers=3) == [k * k for k in range(7)]


def test_the_calls_run_at_once():
    # Each call waits for the other at a barrier: run one after the other, they would time out.
    barrier = threading.Barrier(2, timeout=30)
    assert map_concurrently(lambda k: barrier.wait() >= 0 and k, [1, 2], workers=2) == [1, 2]


def test_jitted_calls_from_threads_give_the_serial_results():
    f = jax.jit(lambda x: jnp.cumsum(jnp.sin(x) ** 2))
    xs = [jnp.linspace(0.0, k, 50) for k in range(6)]
    for got, x in zip(map_concurrently(f, xs, workers=2), xs):
        np.testing.assert_array_equal(got, f(x))


def test_an_exception_in_a_call_reaches_the_caller():
    def fn(k):
        if k == 2:
            raise ValueError("row 2")
        return k

    with pytest.raises(ValueError, match="row 2"):
        map_concurrently(fn, range(4), workers=2)


def test_one_worker_runs_every_call_in_the_calling_thread():
    me = threading.get_ident()
    assert map_concurrently(lambda k: threading.get_ident(), range(3), workers=1) == [me] * 3


def test_a_cpu_process_defaults_to_one_worker_per_core():
    assert default_workers() >= 1
    if jax.default_backend() == "cpu" and jax.local_device_count() == 1:
        from landing_jax._devices import usable_cores

        assert default_workers() == usable_cores()


def test_sub_batches_are_only_made_where_each_keeps_enough_rows():
    assert part_count(2 * MIN_PART_ROWS, 2) == 2
    assert part_count(2 * MIN_PART_ROWS - 1, 2) == 1
    assert part_count(4, 8) == 1  # a small batch stays one program
    assert part_count(256, 4) == 4
    assert part_count(256, 1) == 1


def test_solve_refuses_fewer_than_one_worker_before_compiling_anything():
    import landing_jax

    with pytest.raises(ValueError, match="workers must be at least 1"):
        landing_jax.solve(np.zeros(12), workers=0)
