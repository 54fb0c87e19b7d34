"""Benchmark: the batched collocation solver against scipy.integrate.solve_bvp, side by side.

Problems (fixed): the 16 optimal paths of tests/data/reference_solutions.npz (SciPy solutions
made by experiments/make_test_data.py) with x0 scaled by 1.02 and t_f fixed at the reference
t_f, each warm-started from its reference path (one space-marching step). landing_jax solves a
batch of B of them (problems repeated to fill it); scipy solves each distinct problem once, with
a vectorised NumPy RHS and its analytic SymPy-generated Jacobian, at the same tolerance. Both
run in this one process, so the ratio is robust to machine noise.

    python experiments/bench_solver.py --batch 256
    LANDING_JAX_HOST_DEVICES=2 python experiments/bench_solver.py --batch 256 --chunked-lapack

With D host devices (LANDING_JAX_HOST_DEVICES=D, as for the CLI) the batch is split evenly over
them (`jax.shard_map`); `--chunked-lapack` runs the solver's LAPACK calls in sub-batches that
cannot deadlock there (`landing_jax.bvp._lapack`).

The last printed line is one JSON object: devices, chunked_lapack, paths_per_s, scipy_paths_per_s, ratio, max_abs_diff
(largest |y_ours - y_scipy| on a common grid of 201 points over paths both solved), success
rates and peak_rss_mb.
"""

import argparse
import json
import resource
import sys
import time
from pathlib import Path

from landing_jax.experimental import host_devices_from_environment

host_devices_from_environment()  # before JAX starts its backends

import equinox as eqx  # noqa: E402
import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from jax.sharding import Mesh, NamedSharding, PartitionSpec  # noqa: E402

from landing_jax.baselines.scipy_quadrotor import solve_fixed_time  # noqa: E402
from landing_jax.bvp import CollocationSolver  # noqa: E402
from landing_jax.models import Quadrotor  # noqa: E402
from landing_jax.ocp import LandingArgs, PontryaginBVP  # noqa: E402

REFERENCE = Path(__file__).resolve().parents[1] / "tests" / "data" / "reference_solutions.npz"


def load_problems(path: Path = REFERENCE, scale: float = 1.02):
    """Return (x0 (P, 12), tf (P,), tau (101,), y_guess (P, 101, 24)) of the reference problems."""
    with np.load(path) as ref:
        x0 = ref["x0"] * scale
        y = np.concatenate([ref["x"], ref["lam"]], axis=-1)
        return x0, ref["tf"].copy(), ref["tau"].copy(), y


def interpolate_paths(tau_from, y, tau_to):
    """Linear interpolation of paths (P, M, n) from one grid onto another, (P, len(tau_to), n)."""
    flat = y.transpose(0, 2, 1).reshape(-1, y.shape[1])
    out = np.stack([np.interp(tau_to, tau_from, row) for row in flat])
    return out.reshape(y.shape[0], y.shape[2], -1).transpose(0, 2, 1)


def problem_batch(x0, tf, tau_ref, y_ref, batch, n_nodes):
    """Return (pick, inputs): the problem of each of `batch` rows (the problems repeated), and
    the solver's (tau, y, p, args) for them on a uniform mesh of `n_nodes`."""
    pick = np.resize(np.arange(x0.shape[0]), batch)
    tau = np.linspace(0.0, 1.0, n_nodes)
    y = interpolate_paths(tau_ref, y_ref, tau)[pick]
    inputs = (
        jnp.tile(jnp.asarray(tau), (batch, 1)),
        jnp.asarray(y),
        jnp.zeros((batch, 0)),
        LandingArgs(jnp.asarray(x0[pick]), jnp.asarray(tf[pick])),
    )
    return pick, inputs


def batched_solve(solver, bvp, inputs, devices):
    """Return (solve, inputs): the jitted batched solve, on one device or with the batch split
    over several (`jax.shard_map`), and the inputs placed for it."""
    if len(devices) == 1:
        return eqx.filter_jit(lambda *a: solver.solve(bvp, *a)), inputs
    mesh = Mesh(np.array(devices), ("batch",))
    spec = PartitionSpec("batch")
    solve = eqx.filter_jit(jax.shard_map(lambda *a: solver.solve(bvp, *a), mesh=mesh,
                                         in_specs=spec, out_specs=spec, check_vma=False))
    return solve, jax.device_put(inputs, NamedSharding(mesh, spec))


def run_landing_jax(x0, tf, tau_ref, y_ref, batch, n_nodes, tol, repeats, chunked_lapack=False, batch_chunk=None,
                    update_chunk="auto", staircase_kernel="auto"):
    pick, inputs = problem_batch(x0, tf, tau_ref, y_ref, batch, n_nodes)
    bvp = PontryaginBVP(Quadrotor(), free_time=False)
    solver = CollocationSolver(tol=tol, adapt_initial_mesh=True, chunked_lapack=chunked_lapack,
                               batch_chunk=batch_chunk, update_chunk=update_chunk,
                               staircase_kernel=staircase_kernel)
    solve, inputs = batched_solve(solver, bvp, inputs, jax.devices())
    t0 = time.perf_counter()
    sol = jax.block_until_ready(solve(*inputs))
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        sol = jax.block_until_ready(solve(*inputs))
        times.append(time.perf_counter() - t0)
    return sol, pick, compile_s, min(times)


def run_scipy(x0, tf, tau_ref, y_ref, tol, count):
    results, t0 = [], time.perf_counter()
    for b in range(count):
        results.append(solve_fixed_time(x0[b], tf[b], tau_ref, y_ref[b].T, tol=tol))
    return results, time.perf_counter() - t0


def parse_batch_chunk(text: str):
    """`CollocationSolver(batch_chunk=)` from its command-line spelling: 'none', 'auto' or rows."""
    if text.lower() in ("none", "auto"):
        return None if text.lower() == "none" else "auto"
    if not text.isdigit():
        raise SystemExit(f"--batch-chunk: 'none', 'auto' or a number of rows, not {text!r}")
    return int(text)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--batch", type=int, default=256, help="landing_jax batch size")
    parser.add_argument("--nodes", type=int, default=101, help="mesh nodes per path")
    parser.add_argument("--tol", type=float, default=1e-3, help="tolerance of both solvers")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs (the best is kept)")
    parser.add_argument("--scipy-count", type=int, default=None,
                        help="problems scipy solves (default: all of them)")
    parser.add_argument("--chunked-lapack", action="store_true",
                        help="LAPACK calls in sub-batches (CollocationSolver(chunked_lapack=True))")
    parser.add_argument("--batch-chunk", default="none",
                        help="CollocationSolver(batch_chunk=): rows per chunk, 'none' or 'auto'")
    parser.add_argument("--update-chunk", default="auto",
                        help="CollocationSolver(update_chunk=): rows per chunk of per-row refreshes, 'none' or 'auto'")
    parser.add_argument("--staircase-kernel", default="auto", choices=["auto", "on", "off"],
                        help="CollocationSolver(staircase_kernel=): the compiled CPU factorisation and substitution")
    args = parser.parse_args(argv)
    chunk = parse_batch_chunk(args.batch_chunk)
    kernel = {"auto": "auto", "on": True, "off": False}[args.staircase_kernel]

    x0, tf, tau_ref, y_ref = load_problems()
    count = x0.shape[0] if args.scipy_count is None else min(args.scipy_count, x0.shape[0])
    scipy_results, scipy_s = run_scipy(x0, tf, tau_ref, y_ref, args.tol, count)
    sol, pick, compile_s, ours_s = run_landing_jax(
        x0, tf, tau_ref, y_ref, args.batch, args.nodes, args.tol, args.repeats, args.chunked_lapack, chunk,
        parse_batch_chunk(args.update_chunk), kernel,
    )

    grid = np.linspace(0.0, 1.0, 201)
    ours = np.asarray(sol.evaluate(grid))
    success = np.asarray(sol.success)
    diffs = []
    for b in range(min(args.batch, count)):
        if success[b] and scipy_results[pick[b]].success:
            diffs.append(np.max(np.abs(ours[b] - scipy_results[pick[b]].sol.sol(grid).T)))
    out = {
        "devices": jax.device_count(),
        "chunked_lapack": args.chunked_lapack,
        "batch_chunk": args.batch_chunk,
        "update_chunk": args.update_chunk,
        "staircase_kernel": args.staircase_kernel,
        "batch": args.batch,
        "nodes": args.nodes,
        "tol": args.tol,
        "paths_per_s": args.batch / ours_s,
        "ms_per_path": 1e3 * ours_s / args.batch,
        "scipy_paths_per_s": count / scipy_s,
        "scipy_ms_per_path": 1e3 * scipy_s / count,
        "ratio": (args.batch / ours_s) / (count / scipy_s),
        "success_rate": float(success.mean()),
        "scipy_success_rate": float(np.mean([r.success for r in scipy_results])),
        "max_abs_diff": float(max(diffs)) if diffs else float("nan"),
        "mean_iterations": float(np.mean(np.asarray(sol.iterations))),
        "mean_jacobians": float(np.mean(np.asarray(sol.jacobians))),
        "mean_mesh_refinements": float(np.mean(np.asarray(sol.mesh_refinements))),
        "compile_s": compile_s,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "device": jax.devices()[0].platform,
    }
    print(f"landing_jax: {out['paths_per_s']:.1f} paths/s ({out['ms_per_path']:.2f} ms/path, "
          f"batch {args.batch}, N={args.nodes}, success {out['success_rate']:.3f})")
    print(f"scipy      : {out['scipy_paths_per_s']:.1f} paths/s ({out['scipy_ms_per_path']:.2f} ms/path, "
          f"success {out['scipy_success_rate']:.3f})")
    print(f"ratio {out['ratio']:.1f}x, max |diff| {out['max_abs_diff']:.2e}, peak RSS {out['peak_rss_mb']:.0f} MB")
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
