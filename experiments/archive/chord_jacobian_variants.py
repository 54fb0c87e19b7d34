"""A cheaper chord matrix, tried and rejected: the collocation Jacobian without its h^2 terms.

    python experiments/chord_jacobian_variants.py

`_collocation.jacobian(..., exact_midpoint=False)` has the products J_m (I/2 +- h J / 8) of
the midpoint's chain rule. Dropping their h^2 part (d_left = -I - h/6 (J_i + 2 J_m), likewise
d_right) saves two n x n products per interval, and the chord Newton's fixed point is still the
exact collocation solution. This times both, alternated, on bench_solver.py's 256 problems (101
nodes, tol 1e-3, jnp/LAPACK factorisation: the compiled kernel builds the exact blocks
itself), and prints ms/path, mean iterations and factorisations, and success for each.
"""
import sys
import time
from pathlib import Path

import equinox as eqx
import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from bench_solver import load_problems, problem_batch  # noqa: E402

from landing_jax.bvp import CollocationSolver  # noqa: E402
from landing_jax.bvp import _collocation as colloc  # noqa: E402
from landing_jax.models import Quadrotor  # noqa: E402
from landing_jax.ocp import PontryaginBVP  # noqa: E402

today = colloc.jacobian


def without_h2(bvp, tau, y, p, args, res, exact_midpoint=False):
    """`colloc.jacobian(..., exact_midpoint=False)` less the h^2 parts of its products."""
    n, n_p, dtype = bvp.n_state, bvp.n_params, y.dtype
    jy, jp, bc_left, bc_right = colloc.node_jacobians(bvp, tau, y, p, args)
    jy_mid, jp_mid = 0.5 * (jy[1:] + jy[:-1]), 0.5 * (jp[1:] + jp[:-1])
    h = jnp.diff(tau)[:, None, None]
    eye = jnp.eye(n, dtype=dtype)
    d_left = -eye - h / 6.0 * (jy[:-1] + 2.0 * jy_mid)
    d_right = eye - h / 6.0 * (jy[1:] + 2.0 * jy_mid)
    d_param = -h / 6.0 * (jp[:-1] + 4.0 * jp_mid + jp[1:])
    n_int = tau.shape[0] - 1
    zeros_np_n = jnp.zeros((n_int, n_p, n), dtype)
    eye_p = jnp.broadcast_to(jnp.eye(n_p, dtype=dtype), (n_int, n_p, n_p))
    left = jnp.concatenate([jnp.concatenate([d_left, d_param], -1), jnp.concatenate([zeros_np_n, -eye_p], -1)], -2)
    right = jnp.concatenate([jnp.concatenate([d_right, jnp.zeros((n_int, n, n_p), dtype)], -1),
                             jnp.concatenate([zeros_np_n, eye_p], -1)], -2)
    return colloc.JacobianBlocks(bc_left, left, right, bc_right)


def main():
    x0, tf, tau_ref, y_ref = load_problems()
    _, inputs = problem_batch(x0, tf, tau_ref, y_ref, 256, 101)
    bvp = PontryaginBVP(Quadrotor(), free_time=False)
    solver = CollocationSolver(tol=1e-3, adapt_initial_mesh=True, staircase_kernel=False)
    programs = {}
    for name, jacobian in [("today", today), ("without_h2", without_h2)]:
        colloc.jacobian = jacobian  # read when the solver is traced
        programs[name] = eqx.filter_jit(lambda *a: solver.solve(bvp, *a)).lower(*inputs).compile()
    colloc.jacobian = today
    sols = {name: jax.block_until_ready(f(*inputs)) for name, f in programs.items()}
    times = {name: [] for name in programs}
    for _ in range(4):
        for name, f in programs.items():
            t0 = time.perf_counter()
            jax.block_until_ready(f(*inputs))
            times[name].append(time.perf_counter() - t0)
    for name, s in sols.items():
        print(f"{name}: {min(times[name]) / 256 * 1e3:.3f} ms/path, {float(s.iterations.mean()):.4f} iterations, "
              f"{float(s.jacobians.mean()):.4f} factorisations, success {float(s.success.mean()):.3f}")


if __name__ == "__main__":
    main()
