"""Compaction of the Newton loops or not, on a fresh machine: compile time against speed (issue 27).

    for v in shipped none; do
        LANDING_JAX_CACHE_DIR=$(mktemp -d) python experiments/studies/newton_compaction.py --newton $v
    done

Every Newton loop of the programs (the marches' solves and the strict solves) compacts its last
running rows as `Execution.compaction` says (`shipped`), or never (`none`: only the march loops
compact, so each march body holds one Newton loop instead of two). Answers do not depend on
it. In one fresh process with an empty cache folder (as above), as a notebook user on a new
machine: the first landing (README's state, compiling what it needs), the compiles started in
the background, waited for, then `--singles` S0 states one call each, and `--batch` S0
states `--repeats` times. Run the variants one after another, in one period of the machine.
The last printed line is one JSON object: seconds of each, and each program's compile seconds.
"""

import argparse
import json
import time

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import numpy as np  # noqa: E402

import landing_jax  # noqa: E402
from landing_jax.bvp import Compaction  # noqa: E402
from landing_jax.experimental import programs_made, wait_for_background_compiles  # noqa: E402
from landing_jax.models import sample_initial_states  # noqa: E402
from landing_jax.pipeline._stages import LandingPipeline  # noqa: E402

README_STATE = np.array([3.0, -2.0, 40.0, 0.1, 0.0, -0.2, 0.1, -0.1, 0.5, 0.0, 0.0, 0.0])


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--newton", choices=["shipped", "none"], default="shipped")
    parser.add_argument("--singles", type=int, default=12)
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--seed", type=int, default=2912)
    args = parser.parse_args(argv)
    if args.newton == "none":
        solver = LandingPipeline._solver

        def without_compaction(self, tol, newton=None, **options):
            return eqx.tree_at(lambda s: s.compaction, solver(self, tol, newton, **options), Compaction((), 8))

        LandingPipeline._solver = without_compaction
    x0 = np.asarray(sample_initial_states(jax.random.key(args.seed), args.batch + args.singles))
    t0 = time.perf_counter()
    first = jax.block_until_ready(landing_jax.solve(README_STATE))
    first_s = time.perf_counter() - t0
    first_programs = [p for p in programs_made() if p["source"]]
    wait_for_background_compiles()
    background_s = time.perf_counter() - t0 - first_s
    singles = []
    for x in x0[args.batch :]:
        t0 = time.perf_counter()
        jax.block_until_ready(landing_jax.solve(x).cost)
        singles.append(time.perf_counter() - t0)
    batch, costs = [], None
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        sol = jax.block_until_ready(landing_jax.solve(x0[: args.batch]))
        batch.append((time.perf_counter() - t0) / args.batch)
        costs = np.asarray(sol.cost)
    out = {"newton": args.newton, "first_landing_s": round(first_s, 1), "first_success": bool(first.success[0]),
           "first_programs": {p["name"]: round(p["seconds"], 1) for p in first_programs},
           "background_s": round(background_s, 1),
           "programs": {p["name"]: round(p["seconds"], 1) for p in programs_made() if p["source"]},
           "singles_median_s": round(float(np.median(singles)), 3), "singles_max_s": round(max(singles), 3),
           "singles_at_most_half_s": int(np.sum(np.asarray(singles) <= 0.5)),
           "batch_s_per_path": [round(b, 4) for b in batch],
           "batch_success": int(np.asarray(sol.success).sum()), "batch_cost_sum": float(np.nansum(costs))}
    print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
