"""One program, two host devices and concurrent sub-batches, side by side in one process.

    python experiments/concurrent_batches.py --batch 256 --rounds 3

Starts JAX with two host devices, then solves the same `--batch` uniform samples of S0 (seed
7, as bench_pipeline.py) with `landing_jax.solve`'s pipeline in these ways, alternated for
`--rounds` rounds after one compile run each:

- `one_program`: the whole batch as one program on one device (`workers=1`);
- `two_host_devices`: the batch split over the two host devices (`jax.shard_map`);
- `workers_W`: W sub-batches running at once in host threads on one device, for each W of
  `--workers` (`landing_jax.solve(x0, workers=W)` on a one-device process);
- with `--spread`, also `workers_2_spread`: two sub-batches at once, each on its own host device
  (`jax.default_device` in its thread; each device compiles its own programs).

`--modes` keeps only the named modes (comma-separated; `one_program` is always run).

Each run reports seconds per path and cpu_per_wall (process CPU time over wall time: 2.0 is
both cores busy throughout). The last printed line is one JSON object: per mode the times,
cpu_per_wall and success rate of every round, the best s/path, its speedup over
`one_program`, and the largest cost difference to `one_program` over rows both solved.
"""

import os

os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip()

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import resource  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
from landing_jax.pipeline._pipeline import _resolve_pipeline  # noqa: E402
from landing_jax.pipeline._sharding import batch_mesh  # noqa: E402

from landing_jax._concurrent import map_concurrently  # noqa: E402
from landing_jax.models.quadrotor import sample_initial_states  # noqa: E402
from landing_jax.pipeline._solve import solve_parts  # noqa: E402


def cpu_seconds() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--workers", default="2,4", help="comma-separated sub-batch counts")
    parser.add_argument("--spread", action="store_true", help="also two sub-batches on two devices")
    parser.add_argument("--modes", default=None, help="comma-separated modes to run (default: all)")
    args = parser.parse_args(argv)
    x0 = np.asarray(sample_initial_states(jax.random.key(args.seed), args.batch))
    pipeline = _resolve_pipeline(None, {})
    modes = {"one_program": (None, 1), "two_host_devices": (batch_mesh(), 1)}
    modes.update({f"workers_{w}": (None, int(w)) for w in args.workers.split(",")})
    if args.spread:
        modes["workers_2_spread"] = ("spread", 2)
    if args.modes is not None:
        keep = set(args.modes.split(",")) | {"one_program"}
        modes = {name: mode for name, mode in modes.items() if name in keep}

    chunked = dataclasses.replace(pipeline, chunked_lapack=True)

    def spread(x):
        half = x.shape[0] // 2

        def part(k):
            with jax.default_device(jax.devices()[k]):
                # Programs running at once: no whole-batch LAPACK calls (as `solve_parts`).
                return solve_parts(chunked, x[k * half : (k + 1) * half], None, 1)

        parts = map_concurrently(part, range(2), 2)
        return jax.tree.map(lambda *a: np.concatenate([np.asarray(b) for b in a]), *parts)

    def run(name):
        mesh, workers = modes[name]
        c0, t0 = cpu_seconds(), time.perf_counter()
        if mesh == "spread":
            sol = spread(x0.copy())
        else:
            sol = solve_parts(pipeline, x0.copy(), mesh, workers)
        jax.block_until_ready(sol.tf)
        wall = time.perf_counter() - t0
        return sol, wall, (cpu_seconds() - c0) / wall

    first = {}
    for name in modes:
        sol, wall, _ = run(name)
        first[name] = sol
        print(f"{name}: compile run {wall:.1f} s", flush=True)
    rows = {name: [] for name in modes}
    for _ in range(args.rounds):
        for name in modes:
            sol, wall, cpu = run(name)
            rows[name].append({"s_per_path": wall / args.batch, "cpu_per_wall": cpu,
                               "success_rate": float(np.mean(np.asarray(sol.success)))})
            print(name, rows[name][-1], flush=True)
    best = {name: min(r["s_per_path"] for r in runs) for name, runs in rows.items()}
    base_ok, base_cost = np.asarray(first["one_program"].success), np.asarray(first["one_program"].cost)
    out = {"batch": args.batch, "seed": args.seed, "rounds": args.rounds, "runs": rows,
           "best_s_per_path": best,
           "speedup_over_one_program": {name: best["one_program"] / b for name, b in best.items()}}
    out["max_rel_cost_diff"] = {}
    for name, sol in first.items():
        both = base_ok & np.asarray(sol.success)
        diff = np.abs(np.asarray(sol.cost) - base_cost)[both] / base_cost[both]
        out["max_rel_cost_diff"][name] = float(diff.max()) if both.any() else float("nan")
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
