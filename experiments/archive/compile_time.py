"""Compile and run times of the fast path's program alone, for one batch size.

    python experiments/compile_time.py --batch 64
    XLA_FLAGS=--xla_backend_optimization_level=0 python experiments/compile_time.py --batch 64

Lowers `LandingPipeline.warm_call` (shipped defaults) for `--batch` states of seed 7 as one
program (the cascade runs it as three: `python experiments/program_size.py --compile` times
those), compiles it, and runs it once; prints one JSON line with lower_s, compile_s, run_s, the success rate and
the sum of the costs (to check that a compiler option leaves the answers unchanged).
"""

import argparse
import json
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import numpy as np  # noqa: E402

from landing_jax.models import sample_initial_states  # noqa: E402
from landing_jax.pipeline import default_pipeline  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--batch", type=int, default=64)
    args = parser.parse_args(argv)
    pipeline = default_pipeline()
    x0 = np.asarray(sample_initial_states(jax.random.key(7), args.batch))
    turn = np.zeros(args.batch, np.int32)
    budget = np.full(args.batch, pipeline.warm_control.full_budget(pipeline.warm_attempts), np.int32)
    fn = eqx.filter_jit(lambda p, x, t, b: p.warm_call(x, t, b))
    t0 = time.perf_counter()
    lowered = fn.lower(pipeline, x0, turn, budget)
    lower_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    compiled = lowered.compile()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    sol = jax.block_until_ready(compiled(pipeline, x0, turn, budget))
    run_s = time.perf_counter() - t0
    print(json.dumps({"batch": args.batch, "lower_s": lower_s, "compile_s": compile_s, "run_s": run_s,
                      "success_rate": float(np.asarray(sol.success).mean()),
                      "cost_sum": float(np.nansum(np.asarray(sol.cost)))}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
