"""Chunked LAPACK calls: the same factors and solutions as the plain calls, and no deadlock when
two host devices, or two host threads on one device, factorise at once (each run in a fresh
process, since the device count is fixed when JAX starts)."""

import os
import re
import subprocess
import sys
import textwrap

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_collocation import _random_blocks

from landing_jax._compaction import Compaction
from landing_jax.bvp import LapackStaircase
from landing_jax.bvp import staircase_factor as factor
from landing_jax.bvp import staircase_solve as solve
from landing_jax.bvp._lapack import CHUNK
from landing_jax.models import sample_initial_states
from landing_jax.pipeline import LandingPipeline, default_problem, default_warm_start


def _stack(blocks_list):
    return jax.tree.map(lambda *a: jnp.stack(a), *blocks_list)


@pytest.mark.parametrize("batch", [1, 3, 4, 9])
def test_chunked_factor_and_solve_equal_the_plain_ones_under_vmap(rng, batch):
    """Any batch size, with or without a remainder after the chunks of 4."""
    n_nodes, m, q_a = 7, 5, 2
    blocks = _stack([_random_blocks(rng, n_nodes, m, q_a) for _ in range(batch)])
    rhs = (jnp.asarray(rng.normal(size=(batch, q_a))), jnp.asarray(rng.normal(size=(batch, n_nodes - 1, m))),
           jnp.asarray(rng.normal(size=(batch, m - q_a))))

    def run(chunked):
        lu = jax.vmap(lambda b: factor(b, chunked))(blocks)
        return lu, jax.vmap(lambda lu, *b: solve(lu, *b, chunked=chunked))(lu, *rhs)

    (lu_c, z_c), (lu_p, z_p) = jax.jit(run, static_argnums=0)(True), jax.jit(run, static_argnums=0)(False)
    for a, b in zip(jax.tree.leaves((lu_c, z_c)), jax.tree.leaves((lu_p, z_p))):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=0, atol=1e-13)


_TWO_PROGRAMS = textwrap.dedent(
    """
    import os
    import sys
    if sys.argv[2] == "devices":
        os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=2"
    import jax
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np
    from jax.sharding import Mesh, NamedSharding, PartitionSpec
    sys.path.insert(0, sys.argv[1])
    from test_collocation import _random_blocks
    from landing_jax.bvp import staircase_factor as factor, staircase_solve as solve
    from landing_jax._concurrent import map_concurrently
    from landing_jax.bvp._kernel import available

    # The staircase of the quadrotor's free-time problem (m = 25) on 41 nodes, 32 paths per device.
    rng = np.random.default_rng(0)
    n_nodes, m, q_a, batch = 41, 25, 13, 64
    blocks = jax.tree.map(lambda *a: jnp.stack(a), *[_random_blocks(rng, n_nodes, m, q_a) for _ in range(batch)])
    b = jnp.asarray(rng.normal(size=(batch, n_nodes - 1, m)))

    def iterate(blocks, b, chunked=True, kernel=False):
        def body(_, z):
            lu = jax.vmap(lambda bl: factor(bl, chunked, kernel))(blocks)
            return jax.vmap(lambda lu, z: solve(lu, z[0, :q_a], z[1:], z[0, q_a:], chunked=chunked,
                                                kernel=kernel))(lu, z)
        return jax.lax.fori_loop(0, 20, body, jnp.concatenate([b[:, :1], b], axis=1))

    # The chunked LAPACK calls, and the compiled kernels (no LAPACK call at all), on both devices
    # or in two programs at once on one device (host threads, as `solve`'s sub-batches), against
    # one program on one device (20 repeated solves amplify rounding: the kernels' agreement
    # with LAPACK is test_collocation's).
    for kernel in (False, True) if available() else (False,):
        run = jax.jit(lambda blocks, b: iterate(blocks, b, chunked=not kernel, kernel=kernel))
        one = np.asarray(run(blocks, b))
        assert np.isfinite(one).all()
        if sys.argv[2] == "devices":
            assert jax.device_count() == 2
            mesh = Mesh(np.array(jax.devices()), ("batch",))
            spec = PartitionSpec("batch")
            # check_vma=False, as the library's own shard_maps: FFI calls carry no varying-axes type.
            sharded = jax.shard_map(run, mesh=mesh, in_specs=spec, out_specs=spec, check_vma=False)
            two = np.asarray(jax.jit(sharded)(*jax.device_put((blocks, b), NamedSharding(mesh, spec))))
        else:
            half = batch // 2
            parts = map_concurrently(lambda k: np.asarray(run(*jax.tree.map(lambda a: a[k * half : (k + 1) * half],
                                                                              (blocks, b)))), range(2), 2)
            two = np.concatenate(parts)
        np.testing.assert_allclose(two, one, rtol=1e-11, atol=1e-11)
    print("ok")
    """
)


@pytest.mark.parametrize("where", ["devices", "threads"])
def test_two_programs_factorise_at_once_without_deadlock(where):
    """Two host devices, or two host threads on one device, each running batched factorisations
    and solves in a loop: with plain LAPACK calls this hangs either way (both pool threads wait
    on pieces of their calls); chunked, or with the compiled kernels, it finishes, with the
    answers of one program."""
    env = dict(os.environ)
    env.pop("XLA_FLAGS", None)
    tests_dir = os.path.dirname(os.path.abspath(__file__))
    try:
        run = subprocess.run([sys.executable, "-c", _TWO_PROGRAMS, tests_dir, where], env=env,
                             capture_output=True, text=True, timeout=300)
    except subprocess.TimeoutExpired:
        pytest.fail(f"two programs at once ({where}) deadlocked (no result in 300 s)")
    assert run.returncode == 0, run.stderr[-3000:]
    assert run.stdout.strip().endswith("ok")


def _lapack_batches(hlo_text: str) -> list[int]:
    """The batch size (leading dimension of the first operand) of every LAPACK custom call."""
    calls = re.findall(r"custom_call @lapack_\w+\(.*?\) \{.*?\} : \(tensor<(\d+)x", hlo_text)
    return [int(b) for b in calls]


@pytest.mark.parametrize("stage", ["front", "full"])
def test_a_lapack_solver_for_concurrent_programs_makes_only_small_lapack_calls(stage):
    """The fast path's and the fallback's programs with `LapackStaircase(chunked=True)` (what
    `solve` picks on a CPU where several programs run at once and the kernels are absent), or
    with per-row refreshes of CHUNK rows: every LAPACK call of the lowered program holds at
    most CHUNK matrices, while whole-batch refreshes with plain calls hold whole batches."""
    batch = 8
    x0 = jnp.asarray(sample_initial_states(jax.random.key(0), batch))
    turn, budget = jnp.zeros(batch, jnp.int32), jnp.full(batch, 10, jnp.int32)

    def lowered(linear_solver):
        p = LandingPipeline(default_problem(), default_warm_start(), linear_solver, Compaction((0.25,), 4))
        if stage == "front":
            return eqx.filter_jit(lambda p, x, t, b: p.front(x, t, b)).lower(p, x0, turn, budget).as_text()
        return eqx.filter_jit(lambda p, x: p.full(x)).lower(p, x0).as_text()

    chunked = _lapack_batches(lowered(LapackStaircase(update_chunk=None, chunked=True)))
    assert chunked and max(chunked) <= CHUNK
    rows = _lapack_batches(lowered(LapackStaircase(update_chunk=CHUNK, chunked=True)))
    assert rows and max(rows) <= CHUNK
    assert max(_lapack_batches(lowered(LapackStaircase(update_chunk=None, chunked=False)))) >= batch
