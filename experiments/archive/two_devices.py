"""One host device against two, and against two concurrent halves, on bench_solver.py's problems.

    python experiments/two_devices.py --batch 256 --rounds 3

Starts JAX with two host devices. Then it times the same batched solve, in alternation for
`--rounds` rounds, on one device (whole-batch LAPACK calls, as the single-device default), split
over both (`jax.shard_map`, `chunked_lapack=True`, as `landing_jax.solve` runs on several host
devices), and as two halves running at once in host threads on one device
(`landing_jax._concurrent.map_concurrently`, `chunked_lapack=True`, as `landing_jax.solve`'s
concurrent sub-batches). The last printed line is one JSON object: the best time of each, the
speedups over one device, and cpu_per_wall (process CPU time over wall time, best run).
"""

import os

os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip()

import argparse  # noqa: E402
import json  # noqa: E402
import resource  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
from bench_solver import batched_solve, load_problems, problem_batch  # noqa: E402

from landing_jax._concurrent import map_concurrently  # noqa: E402
from landing_jax.bvp import CollocationSolver  # noqa: E402
from landing_jax.models import Quadrotor  # noqa: E402
from landing_jax.ocp import PontryaginBVP  # noqa: E402


def cpu_seconds() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--nodes", type=int, default=101)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args(argv)
    x0, tf, tau_ref, y_ref = load_problems()
    _, inputs = problem_batch(x0, tf, tau_ref, y_ref, args.batch, args.nodes)
    bvp = PontryaginBVP(Quadrotor(), free_time=False)
    one, one_inputs = batched_solve(CollocationSolver(adapt_initial_mesh=True), bvp, inputs, jax.devices()[:1])
    two, two_inputs = batched_solve(CollocationSolver(adapt_initial_mesh=True, chunked_lapack=True), bvp,
                                    inputs, jax.devices())
    half_solve, _ = batched_solve(CollocationSolver(adapt_initial_mesh=True, chunked_lapack=True), bvp, inputs,
                                  jax.devices()[:1])
    half = args.batch // 2
    halves = [jax.tree.map(lambda a, k=k: a[k * half : (k + 1) * half], inputs) for k in range(2)]

    def concurrent(*_):
        parts = map_concurrently(lambda x: jax.block_until_ready(half_solve(*x)), halves, 2)
        return jax.tree.map(lambda *a: jnp.concatenate(a), *parts)

    runs = {"one_device": (one, one_inputs), "two_devices": (two, two_inputs), "two_halves": (concurrent, inputs)}
    results = {name: jax.block_until_ready(fn(*x)) for name, (fn, x) in runs.items()}  # compile
    times = {name: [] for name in runs}
    cpu = {name: [] for name in runs}
    for _ in range(args.rounds):
        for name, (fn, x) in runs.items():
            c0, t0 = cpu_seconds(), time.perf_counter()
            jax.block_until_ready(fn(*x))
            times[name].append(time.perf_counter() - t0)
            cpu[name].append((cpu_seconds() - c0) / times[name][-1])
    best = {name: min(t) for name, t in times.items()}
    diff = {name: float(np.max(np.abs(np.asarray(results["one_device"].y) - np.asarray(r.y))))
            for name, r in results.items()}
    out = {"batch": args.batch, "nodes": args.nodes, "rounds": args.rounds,
           "ms_per_path": {name: 1e3 * t / args.batch for name, t in best.items()},
           "times_s": times, "speedup": best["one_device"] / best["two_devices"],
           "speedup_over_one_device": {name: best["one_device"] / b for name, b in best.items()},
           "cpu_per_wall": {name: c[int(np.argmin(times[name]))] for name, c in cpu.items()},
           "success": {name: float(np.asarray(r.success).mean()) for name, r in results.items()},
           "max_abs_diff": diff}
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
