"""The pipeline with its solvers' per-path pieces in chunks of rows against whole-batch vmaps,
side by side in one process.

    python experiments/batch_chunk.py --batch 64 --rounds 3

Solves `--batch` uniform states of S0 (seed 7, the states of bench_pipeline.py) with
`landing_jax.solve` for each `batch_chunk` in `--chunks` (default: none, then 4, the CPU
default): both are compiled first, then timed alternately for `--rounds` rounds, so that the
machine's drift reaches both alike. Prints the best second per path of each, their ratio, and
the largest difference of t_f and cost between them; the last line is one JSON object.
"""

import argparse
import json
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from bench_solver import parse_batch_chunk  # noqa: E402

import landing_jax  # noqa: E402
from landing_jax.models.quadrotor import sample_initial_states  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--chunks", default="none,4", help="comma-separated batch_chunk values")
    args = parser.parse_args(argv)
    x0 = np.asarray(sample_initial_states(jax.random.key(args.seed), args.batch))
    chunks = [parse_batch_chunk(c) for c in args.chunks.split(",")]
    compile_s, best, sols = {}, {}, {}
    for c in chunks:
        t0 = time.perf_counter()
        sols[c] = landing_jax.solve(x0, batch_chunk=c)
        jax.block_until_ready(sols[c].tf)
        compile_s[c] = time.perf_counter() - t0
        best[c] = np.inf
    for _ in range(args.rounds):
        for c in chunks:
            t0 = time.perf_counter()
            jax.block_until_ready(landing_jax.solve(x0.copy(), batch_chunk=c).tf)
            best[c] = min(best[c], (time.perf_counter() - t0) / args.batch)
    ref = sols[chunks[0]]
    out = {
        "batch": args.batch,
        "rounds": args.rounds,
        "s_per_path": {str(c): best[c] for c in chunks},
        "compile_s": {str(c): compile_s[c] for c in chunks},
        "speedup_over_first": {str(c): best[chunks[0]] / best[c] for c in chunks},
        "success": {str(c): int(np.asarray(sols[c].success).sum()) for c in chunks},
        "max_abs_diff_tf": max(float(np.max(np.abs(np.asarray(sols[c].tf) - np.asarray(ref.tf)))) for c in chunks),
        "max_abs_diff_cost": max(float(np.max(np.abs(np.asarray(sols[c].cost) - np.asarray(ref.cost))))
                                 for c in chunks),
    }
    for c in chunks:
        print(f"batch_chunk={c}: {best[c]:.4f} s/path (best of {args.rounds}), compile {compile_s[c]:.0f} s, "
              f"{out['success'][str(c)]}/{args.batch} solved")
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
