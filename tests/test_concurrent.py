"""Independent calls run at once in host threads: the results come back in order, the calls
really overlap, an exception reaches the caller, and one worker means no thread at all; the
default execution runs one program per usable core on a CPU."""

import threading

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from landing_jax._concurrent import map_concurrently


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


def test_a_cpu_process_runs_one_program_per_usable_core_by_default():
    from landing_jax._devices import usable_cores
    from landing_jax.pipeline import default_execution

    execution = default_execution()
    assert execution.workers >= 1
    if jax.default_backend() == "cpu" and jax.local_device_count() == 1:
        assert execution.workers == usable_cores()


@pytest.mark.parametrize("field", ["rows", "fallback_rows", "workers"])
def test_an_execution_refuses_fewer_than_one_row_or_worker(field):
    from landing_jax.bvp import LapackStaircase
    from landing_jax.pipeline import Execution

    with pytest.raises(ValueError, match=f"Execution.{field} must be at least 1"):
        Execution(linear_solver=LapackStaircase(), **{field: 0})
