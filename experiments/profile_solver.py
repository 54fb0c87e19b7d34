"""Where the solver's time goes: each piece jitted and timed alone, then whole solves.

    python experiments/profile_solver.py 256 101     # batch, mesh nodes

Problems as in bench_solver.py. Prints ms per path for the residual, the Jacobian blocks (exact
and averaged midpoints), the RHS Jacobians at the nodes alone, the staircase factorisation and
one chord solve (each vmapped over the whole batch; jnp/LAPACK, then the compiled kernels), then
the solver's own pieces (Jacobian blocks with averaged midpoints and their factorisation in one,
and one substitution) with the whole batch vmapped and in chunks of 4 rows (`batch_chunk`), with
and without the kernels, and whole solves with several solver options (with their mean
iterations, factorisations and success).
"""
import sys
import time
from pathlib import Path

import equinox as eqx
import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from bench_solver import interpolate_paths, load_problems  # noqa: E402

from landing_jax.bvp import CollocationSolver  # noqa: E402
from landing_jax.experimental import collocation as colloc  # noqa: E402
from landing_jax.experimental import staircase as st  # noqa: E402
from landing_jax.models import Quadrotor  # noqa: E402
from landing_jax.ocp import LandingArgs, PontryaginBVP  # noqa: E402

B, N = int(sys.argv[1]), int(sys.argv[2])
x0, tf, tr, yr = load_problems()
pick = np.resize(np.arange(len(x0)), B)
tau = jnp.tile(jnp.linspace(0, 1, N), (B, 1))
y = jnp.asarray(interpolate_paths(tr, yr, np.linspace(0, 1, N))[pick])
p = jnp.zeros((B, 0))
args = LandingArgs(jnp.asarray(x0[pick]), jnp.asarray(tf[pick]))
bvp = PontryaginBVP(Quadrotor(), free_time=False)


def timeit(name, f, *a):
    f = eqx.filter_jit(f)
    jax.block_until_ready(f(*a))
    t = time.perf_counter()
    for _ in range(3):
        r = jax.block_until_ready(f(*a))
    print(f"{name}: {(time.perf_counter() - t) / 3 / B * 1e3:.3f} ms/path")
    return r


res = timeit("residual", lambda tau, y, p, a: jax.vmap(colloc.residual, in_axes=(None, 0, 0, 0, 0))(bvp, tau, y, p, a),
             tau, y, p, args)
blocks = timeit("jacobian",
                lambda tau, y, p, a, r: jax.vmap(lambda *z: colloc.jacobian(bvp, *z, True))(tau, y, p, a, r),
                tau, y, p, args, res)
timeit("jacobian avg", lambda tau, y, p, a, r: jax.vmap(lambda *z: colloc.jacobian(bvp, *z, False))(tau, y, p, a, r),
       tau, y, p, args, res)
# What the averaged-midpoint blocks are built from: the RHS Jacobians at the nodes (and the
# boundary rows), which the fused kernel takes.
timeit("node jacobians", lambda tau, y, p, a: jax.vmap(lambda *z: colloc.node_jacobians(bvp, *z))(tau, y, p, a),
       tau, y, p, args)
lu = timeit("factor", jax.vmap(st.factor), blocks)
z = timeit("solve", lambda lu, r: jax.vmap(lambda lu_i, rr: st.solve(lu_i, *colloc.residual_vector(rr, 0)))(lu, r),
           lu, res)
# The compiled kernels (landing_jax.bvp._kernel): the same factors and solutions.
lu_k = timeit("factor, compiled kernel", jax.vmap(lambda b: st.factor(b, kernel=True)), blocks)
kernel_solve = lambda lu_i, rr: st.solve(lu_i, *colloc.residual_vector(rr, 0), kernel=True)
z_k = timeit("solve, compiled kernel", lambda lu, r: jax.vmap(kernel_solve)(lu, r), lu_k, res)
factor_diff = max(float(jnp.max(jnp.abs(a - b))) for a, b in zip(jax.tree.leaves(lu_k), jax.tree.leaves(lu)))
print(f"   kernel - jnp: factors max abs {factor_diff:.2e}, solution max abs {float(jnp.max(jnp.abs(z_k - z))):.2e}, "
      f"max |z| {float(jnp.max(jnp.abs(z))):.2e}")
for chunk in (None, 4):
    for kernel in (False, True):
        newton = CollocationSolver(batch_chunk=chunk, staircase_kernel=kernel).newton
        lu_c = timeit(f"solver's jacobian avg + factor, batch_chunk={chunk}, kernel={kernel}",
                      lambda tau, y, p, a, r: newton.factor(bvp, tau, y, p, a, r), tau, y, p, args, res)
        timeit(f"solver's substitution, batch_chunk={chunk}, kernel={kernel}",
               lambda lu, r: newton.substitute(bvp, lu, r), lu_c, res)
for kw in [dict(max_mesh_refinements=0), dict(max_mesh_refinements=0, adapt_initial_mesh=True),
           dict(adapt_initial_mesh=True), dict(adapt_initial_mesh=True, staircase_kernel=False),
           dict(adapt_initial_mesh=True, exact_midpoint_jacobian=False)]:
    s = CollocationSolver(tol=1e-3, **kw)
    sol = timeit(str(kw), lambda *a: s.solve(bvp, *a), tau, y, p, args)
    print("   it", float(sol.iterations.mean()), "jac", float(sol.jacobians.mean()), "succ", float(sol.success.mean()))
