"""One host device against two, side by side in one process, on bench_solver.py's problems.

    python experiments/two_devices.py --batch 256 --rounds 3

Starts JAX with two host devices. Then it times the same batched solve, in alternation for
`--rounds` rounds, on one device (whole-batch LAPACK calls, as the single-device default) and
split over both (`jax.shard_map`, `chunked_lapack=True`, as `landing_jax.solve` runs on several
host devices). The last printed line is one JSON object: the best time of each and their ratio.
"""

import os

os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip()

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import equinox as eqx  # noqa: E402
import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from bench_solver import interpolate_paths, load_problems  # noqa: E402
from jax.sharding import Mesh, NamedSharding, PartitionSpec  # noqa: E402

from landing_jax.bvp import CollocationSolver  # noqa: E402
from landing_jax.models import Quadrotor  # noqa: E402
from landing_jax.ocp import LandingArgs, PontryaginBVP  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--nodes", type=int, default=101)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args(argv)
    x0, tf, tau_ref, y_ref = load_problems()
    pick = np.resize(np.arange(x0.shape[0]), args.batch)
    tau = np.linspace(0.0, 1.0, args.nodes)
    inputs = (jnp.tile(jnp.asarray(tau), (args.batch, 1)), jnp.asarray(interpolate_paths(tau_ref, y_ref, tau)[pick]),
              jnp.zeros((args.batch, 0)), LandingArgs(jnp.asarray(x0[pick]), jnp.asarray(tf[pick])))
    bvp = PontryaginBVP(Quadrotor(), free_time=False)
    one_solver = CollocationSolver(adapt_initial_mesh=True)
    two_solver = CollocationSolver(adapt_initial_mesh=True, chunked_lapack=True)
    one = eqx.filter_jit(lambda *a: one_solver.solve(bvp, *a))
    mesh = Mesh(np.array(jax.devices()), ("batch",))
    spec = PartitionSpec("batch")
    two = eqx.filter_jit(jax.shard_map(lambda *a: two_solver.solve(bvp, *a), mesh=mesh, in_specs=spec,
                                       out_specs=spec, check_vma=False))
    sharded = jax.device_put(inputs, NamedSharding(mesh, spec))
    runs = {"one_device": (one, inputs), "two_devices": (two, sharded)}
    results = {name: jax.block_until_ready(fn(*x)) for name, (fn, x) in runs.items()}  # compile
    times = {name: [] for name in runs}
    for _ in range(args.rounds):
        for name, (fn, x) in runs.items():
            t0 = time.perf_counter()
            jax.block_until_ready(fn(*x))
            times[name].append(time.perf_counter() - t0)
    best = {name: min(t) for name, t in times.items()}
    diff = float(np.max(np.abs(np.asarray(results["one_device"].y) - np.asarray(results["two_devices"].y))))
    out = {"batch": args.batch, "nodes": args.nodes, "rounds": args.rounds,
           "ms_per_path": {name: 1e3 * t / args.batch for name, t in best.items()},
           "times_s": times, "speedup": best["one_device"] / best["two_devices"],
           "success": {name: float(np.asarray(r.success).mean()) for name, r in results.items()},
           "max_abs_diff": diff}
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
