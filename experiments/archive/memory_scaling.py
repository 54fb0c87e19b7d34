"""Memory of the compiled pipeline against the batch size, from XLA's buffer assignment.

    python experiments/memory_scaling.py                       # B = 4, 8, 16 (about 10 min)
    python experiments/memory_scaling.py --batches 4,8 --yaw-wrap none

Compiles (does not run) the computation of `landing_jax.solve`, `pipeline(x0)` under `jax.jit`
(the pipeline's few arrays become constants instead of arguments), for each batch size and reads
`compiled.memory_analysis()`: the arguments, outputs and temporary buffers the program needs
at run time (XLA allocates them when it runs; on CPU that is host memory). A least-squares line
through them gives bytes per row and a fixed part, and from those the predicted program memory
for a batch of 1024 in one program and for the chunk sizes of `landing_jax.solve_verified`
(which solves a large batch in chunks, one compiled program reused), with the largest chunk
that stays under `--budget-gb`. Process memory beyond the program (the Python interpreter, JAX
and the compiler's own peak while it compiles) is measured as the peak RSS of this process.

Writes results/memory/memory.csv (one row per compiled batch size) and memory.json, and prints
the JSON as its last line.
"""

import argparse
import csv
import json
import resource
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from landing_jax.models import sample_initial_states  # noqa: E402
from landing_jax.pipeline import default_pipeline  # noqa: E402


def program_bytes(pipeline, batch: int) -> dict:
    """Compile `pipeline` for a batch of `batch` rows; return its memory_analysis in bytes."""
    x0 = sample_initial_states(jax.random.key(0), batch)
    start = time.perf_counter()
    compiled = jax.jit(lambda x: pipeline(x)).lower(x0).compile()
    stats = compiled.memory_analysis()
    row = dict(
        batch=batch,
        candidates_per_row=pipeline.n_candidates,
        argument_bytes=stats.argument_size_in_bytes,
        output_bytes=stats.output_size_in_bytes,
        temp_bytes=stats.temp_size_in_bytes,
        compile_s=round(time.perf_counter() - start, 1),
    )
    row["total_bytes"] = row["argument_bytes"] + row["output_bytes"] + row["temp_bytes"]
    return row


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--batches", default="4,8,16", help="comma-separated batch sizes to compile")
    parser.add_argument("--yaw-wrap", default=None, choices=["none", "predictor", "all"],
                        help="candidate yaw copies (default: shipped)")
    parser.add_argument("--n-nodes", type=int, default=None)
    parser.add_argument("--budget-gb", type=float, default=8.0)
    parser.add_argument("--out", default="results/memory")
    args = parser.parse_args(argv)

    options = {k: v for k, v in dict(yaw_wrap=args.yaw_wrap, n_nodes=args.n_nodes).items() if v is not None}
    pipeline = default_pipeline(**options)
    rows = []
    for batch in [int(b) for b in args.batches.split(",")]:
        rows.append(program_bytes(pipeline, batch))
        print(rows[-1], flush=True)

    batches = np.array([r["batch"] for r in rows], float)
    totals = np.array([r["total_bytes"] for r in rows], float)
    per_row, fixed = np.polyfit(batches, totals, 1)
    fit_error = float(np.max(np.abs(per_row * batches + fixed - totals) / totals))
    process_gb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    predict_gb = lambda b: (per_row * b + fixed) / 2**30
    chunks = [2**k for k in range(2, 11)]
    fitting = [c for c in chunks if predict_gb(c) + process_gb <= args.budget_gb]
    summary = dict(
        options=options,
        n_nodes=pipeline.n_nodes,
        candidates_per_row=pipeline.n_candidates,
        mb_per_row=per_row / 2**20,
        fixed_mb=fixed / 2**20,
        max_rel_fit_error=fit_error,
        process_peak_rss_gb=process_gb,
        program_gb_at={str(c): predict_gb(c) for c in chunks},
        budget_gb=args.budget_gb,
        largest_chunk_within_budget=max(fitting) if fitting else None,
    )

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "memory.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    (out / "memory.json").write_text(json.dumps(summary, indent=1))
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
