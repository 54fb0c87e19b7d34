"""The fast path alone (warm starts from the library, no fallback) on N uniform states of S0.

    python experiments/fast_path.py --n 256 --neighbours 1 --attempts 4 --other-way 1.0 [--by-turn]

Runs the fast path (`solve_fast`: `LandingPipeline.warm_call` on every state, then again
from the landings that turn the other way on the states whose solution turns by more than
`--other-way` rad in yaw, or that failed; `--other-way none`: no second solve) on `--n`
states (seed 7, the states of bench_pipeline.py), once to compile and once timed. Reports
the share of states it solves (every success strictly checked), the time per state, the
warm march's trials and Newton iterations per kept candidate, and the failure reasons.
With `--against OTHER.json` (another run on the same states) it also counts the states whose
cost is more than 1e-4 (relative) above or below that run's, among those both solved: the
designs' effect on which extremal is found. The JSON also holds, per state, the first
solve's cost and yaw turn and the second solve's cost (None where it did not run), from
which other thresholds can be read off a run with `--other-way 0`. One row of the lever
table in docs/results.md per run.
The last printed line is one JSON object; it is also written to `--out`.
"""

import argparse
import json
import sys
import time
from pathlib import Path

from landing_jax.cli import _use_host_devices

_use_host_devices()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
from bench_solver import parse_batch_chunk  # noqa: E402
from landing_jax.pipeline._sharding import batch_mesh  # noqa: E402

from landing_jax import status_messages  # noqa: E402
from landing_jax.continuation import WarmMarch  # noqa: E402
from landing_jax.models import sample_initial_states  # noqa: E402
from landing_jax.pipeline import default_pipeline  # noqa: E402
from landing_jax.pipeline._cascade import _stage, keep_cheaper, second_solve  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--n", type=int, default=256)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--neighbours", type=int, default=1)
    parser.add_argument("--attempts", type=int, default=4, help="starts per candidate")
    parser.add_argument("--by-turn", action="store_true",
                        help="the nearest of each yaw-turn direction in turn, not the nearest neighbours")
    parser.add_argument("--other-way", default="1.0",
                        help="yaw turn (rad) above which a state is solved again the other way; none: never")
    parser.add_argument("--mesh-refinements", type=int, default=1,
                        help="mesh refinement rounds of the final solve")
    parser.add_argument("--other-way-trials", type=int, default=16,
                        help="warm-march trials of the second solve, over all starts")
    parser.add_argument("--refine-fraction", type=float, default=0.125,
                        help="share of the batch re-solved on the 2N - 1 node mesh (0: none)")
    parser.add_argument("--against", help="another run's JSON, to compare costs with")
    parser.add_argument("--max-trials", type=int, default=24)
    parser.add_argument("--first-step", type=float, default=0.5)
    parser.add_argument("--warm-nodes", type=int, default=41)
    parser.add_argument("--update-chunk", default="auto",
                        help="update_chunk of every solver (rows per chunk of Jacobian refreshes); none: whole batch")
    parser.add_argument("--library", default="default")
    parser.add_argument("--out", default="results/fast_path.json")
    args = parser.parse_args(argv)

    pipeline = default_pipeline(library=args.library, warm_neighbours=args.neighbours,
                                warm_attempts=args.attempts, warm_by_turn=args.by_turn,
                                warm_other_way=None if args.other_way == "none" else float(args.other_way),
                                warm_mesh_refinements=args.mesh_refinements,
                                warm_refine_fraction=args.refine_fraction,
                                warm_other_way_trials=args.other_way_trials,
                                warm_nodes=args.warm_nodes,
                                update_chunk=parse_batch_chunk(args.update_chunk),
                                warm_control=WarmMarch(first_step=args.first_step,
                                                       max_trials=args.max_trials))
    mesh = batch_mesh() if jax.local_device_count() > 1 else None
    x0 = np.asarray(sample_initial_states(jax.random.key(args.seed), args.n))

    seconds = {}

    def fast_path(x0):
        # `solve_fast`, step by step, to record and time both solves.
        t0 = time.perf_counter()
        first = jax.block_until_ready(_stage(pipeline, x0, True, mesh))
        seconds["first"] = time.perf_counter() - t0
        if pipeline.warm_other_way is None:
            return first, first, np.zeros(0, int), None
        t0 = time.perf_counter()
        rows, second = jax.block_until_ready(second_solve(pipeline, x0, first, mesh))
        seconds["second"] = time.perf_counter() - t0
        if second is None:
            return first, first, rows, None
        return keep_cheaper(first, rows, second, pipeline.warm_neighbours), first, rows, second

    t0 = time.perf_counter()
    jax.block_until_ready(fast_path(x0)[0].tf)
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    sol, first, rows, second = fast_path(x0.copy())
    jax.block_until_ready(sol.tf)
    s_per_state = (time.perf_counter() - t0) / args.n
    ok = np.asarray(sol.success)
    # The cost of a batch with no real row (the padding of the second solve).
    t0 = time.perf_counter()
    jax.block_until_ready(_stage(pipeline, np.full_like(x0, np.nan), True, mesh).tf)
    seconds["empty_batch"] = time.perf_counter() - t0
    out = {
        "n": args.n, "neighbours": args.neighbours, "attempts": args.attempts,
        "by_turn": args.by_turn, "other_way": args.other_way, "second_rows": int(rows.size),
        "first_rate": float(np.asarray(first.success).mean()), "mesh_refinements": args.mesh_refinements,
        "refine_fraction": args.refine_fraction, "other_way_trials": args.other_way_trials,
        "max_trials": args.max_trials,
        "first_step": args.first_step, "warm_nodes": args.warm_nodes,
        "update_chunk": args.update_chunk,
        "library_size": pipeline.library.size, "devices": len(jax.devices()),
        "fast_path_rate": float(ok.mean()), "s_per_state": s_per_state,
        "mean_trials": float(np.asarray(sol.homotopy_steps)[ok].mean()),
        "mean_iterations": float(np.asarray(sol.iterations)[ok].mean()),
        "failures": {r: int(c) for r, c in zip(*np.unique(status_messages(np.asarray(sol.status))[~ok],
                                                          return_counts=True))},
        "compile_s": compile_s, "seconds": seconds,
    }
    if second is not None:
        ok2 = np.asarray(second.success)[: rows.size]
        out["second_mean_trials"] = float(np.asarray(second.homotopy_steps)[: rows.size][ok2].mean())
        out["second_mean_iterations"] = float(np.asarray(second.iterations)[: rows.size][ok2].mean())
    cost = np.asarray(sol.cost)
    if args.against:
        other = np.asarray(json.loads(Path(args.against).read_text())["cost"], float)
        both = ok & np.isfinite(other)
        rel = (cost[both] - other[both]) / other[both]
        out["against"] = {"file": args.against, "both_solved": int(both.sum()),
                          "above_1e-4": int((rel > 1e-4).sum()), "below_1e-4": int((rel < -1e-4).sum())}
    listed = lambda a: [float(c) if np.isfinite(c) else None for c in np.asarray(a)]
    out["cost"] = listed(cost)
    first_x = np.asarray(first.x)
    out["first_cost"], out["first_turn"] = listed(first.cost), listed(first_x[:, -1, 8] - first_x[:, 0, 8])
    out["first_trials"] = listed(first.homotopy_steps)
    second_cost, second_trials = np.full(args.n, np.nan), np.full(args.n, np.nan)
    if second is not None:
        second_cost[rows] = np.asarray(second.cost)[: rows.size]
        second_trials[rows] = np.asarray(second.homotopy_steps)[: rows.size]
    out["second_cost"], out["second_trials"] = listed(second_cost), listed(second_trials)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1))
    print(json.dumps({k: v for k, v in out.items() if not isinstance(v, list)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
