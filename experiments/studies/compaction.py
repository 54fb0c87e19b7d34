"""Compaction variants of the programs' loops, and rows per program, side by side in one
process (issue 27).

    python experiments/studies/compaction.py '{"fractions": [0.25, 0.0625], "min_rows": 32}' \
        '{"fractions": [0.25, 0.0625], "min_rows": 8}' '{"fractions": [0.25, 0.0625], "min_rows": 2}' \
        --batch 256 --singles 12

    python experiments/studies/compaction.py '{"rows": 32}' '{"rows": 8}' '{"rows": 4}' --repeats 3

Each variant is a JSON object of `landing_jax.bvp.Compaction` fields and optionally `rows`
(`Execution.rows`), put into the default `Execution` (the fields it leaves out keep their
defaults; nothing else changes, and answers must not). Per variant, in one process:

1. the first call on `--batch` uniform S0 states (seed `--seed`, this study's own), which
   compiles the variant's programs (or loads them from the cache), and the background compiles
   it starts, waited for;
2. then, `--repeats` times, the variants in turn (so that a busy spell of the machine falls on
   all of them): the batch again, timed, and `--singles` single states one call each (the
   same states for every variant), timed;
3. the costs of every row against the first variant's (the largest relative difference).

One JSON line per variant: compile seconds (of the first call, and of every program it
compiled, the background's included), seconds per path of the batch (each repeat), the
single states' median and largest seconds and how many took at most 0.5 s, success counts and
the cost difference.
"""

import argparse
import dataclasses
import json
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import landing_jax  # noqa: E402
from landing_jax.bvp import Compaction  # noqa: E402
from landing_jax.experimental import programs_made, wait_for_background_compiles  # noqa: E402
from landing_jax.models.quadrotor import sample_initial_states  # noqa: E402
from landing_jax.pipeline import default_execution  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("variants", nargs="+", help='Compaction fields as JSON, e.g. \'{"min_rows": 2}\'')
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--singles", type=int, default=12)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--seed", type=int, default=2911)
    args = parser.parse_args(argv)
    x0 = np.asarray(sample_initial_states(jax.random.key(args.seed), args.batch + args.singles))
    batch, singles = x0[: args.batch], x0[args.batch :]
    base = default_execution()
    runs = []
    for text in args.variants:
        fields = json.loads(text)
        fields = {k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()}
        rows = fields.pop("rows", base.rows)
        compaction = Compaction(**fields) if fields else base.compaction
        execution = dataclasses.replace(base, rows=rows, compaction=compaction)
        made = len(programs_made())
        start = time.perf_counter()
        sol = landing_jax.solve(batch, execution=execution)
        jax.block_until_ready(sol.cost)
        compile_s = time.perf_counter() - start
        wait_for_background_compiles()
        programs = {p["name"]: round(p["seconds"], 1) for p in programs_made()[made:] if p["source"] == "compiled"}
        fields = {**fields, "rows": rows}
        runs.append(dict(variant=fields, execution=execution, compile_s=round(compile_s, 1),
                         programs_compiled_s=programs, s_per_path=[],
                         singles_s=[], cost=np.asarray(sol.cost), success=int(np.asarray(sol.success).sum())))
    for _ in range(args.repeats):
        for run in runs:
            start = time.perf_counter()
            sol = landing_jax.solve(batch.copy(), execution=run["execution"])
            jax.block_until_ready(sol.cost)
            run["s_per_path"].append(round((time.perf_counter() - start) / args.batch, 4))
            run["again_equal"] = bool(np.array_equal(np.asarray(sol.cost), run["cost"], equal_nan=True))
            for x in singles:
                start = time.perf_counter()
                jax.block_until_ready(landing_jax.solve(x, execution=run["execution"]).cost)
                run["singles_s"].append(time.perf_counter() - start)
    first = runs[0]["cost"]
    for run in runs:
        both = np.isfinite(first) & np.isfinite(run["cost"])
        s = np.asarray(run.pop("singles_s"))
        run.pop("execution")
        cost = run.pop("cost")
        variant = {k: list(v) if isinstance(v, tuple) else v for k, v in run["variant"].items()}
        print(json.dumps({**run, "variant": variant,
                          "singles_median_s": round(float(np.median(s)), 3), "singles_max_s": round(float(s.max()), 3),
                          "singles_at_most_0.5": f"{int(np.sum(s <= 0.5))}/{s.size}",
                          "max_rel_cost_difference": float(np.max(np.abs(cost[both] - first[both]) / first[both]))}),
              flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
