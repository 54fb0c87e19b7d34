"""Compare space-marching designs inside the full pipeline, on the same states in one run.

    python experiments/compare_marching.py --batch 64 --configs \
      '[{"schedule": "geometric", "march_max_iterations": 8, "march_max_jacobians": 3},
        {"schedule": "adaptive", "march_max_iterations": 8, "march_max_jacobians": 3}]'

Each config is a dict of `LandingPipeline` fields. Per config it prints one JSON line: compile
time, ms per path (second call), success rate, mean homotopy steps (trials for the adaptive
march) of the successes, and the failure reasons.
"""

import argparse
import json
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import landing_jax  # noqa: E402
from landing_jax.models.quadrotor import sample_initial_states  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--configs", required=True, help="JSON list of dicts of pipeline fields")
    args = parser.parse_args(argv)
    x0 = np.asarray(sample_initial_states(jax.random.key(args.seed), args.batch))
    for cfg in json.loads(args.configs):
        t = time.perf_counter()
        jax.block_until_ready(landing_jax.solve(x0, **cfg).tf)
        first = time.perf_counter() - t
        t = time.perf_counter()
        sol = landing_jax.solve(x0.copy(), **cfg)
        jax.block_until_ready(sol.tf)
        dt = time.perf_counter() - t
        ok = np.asarray(sol.success)
        print(json.dumps(dict(
            cfg=cfg, compile_s=round(first - dt, 1), ms_per_path=round(dt / args.batch * 1e3, 1),
            success=float(ok.mean()), steps=float(np.asarray(sol.homotopy_steps)[ok].mean()),
            mean_cost=float(np.nanmean(np.asarray(sol.cost))),
            reasons=sorted(set(r for r, o in zip(sol.reasons, ok) if not o)),
        )), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
