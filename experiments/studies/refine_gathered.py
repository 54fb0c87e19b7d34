"""The fast path's finer-mesh solve (`refine`) three ways, side by side in one process (issue 27).

    python experiments/studies/refine_gathered.py              # 256 S0 states of its own seed

`front` solves the states in programs of `Execution.rows` rows; the programs with a row whose
error estimate is above tol (`Status.TOLERANCE_NOT_MET`) are then refined
- each in its own `refine`, a share of 0.125 of its rows at a time (one row of 8: the shipped
  setting before docs/history.md 24),
- each in its own `refine`, all its rows at once (`WarmStart.refine_fraction` 1.0),
- gathered from every program into full ones (`Stages._refine_packed`, refine_fraction 1.0:
  what `Stages.warm_rows` ships),
in turn, `--repeats` times. Prints one JSON line per way and round (seconds of the refines
alone), and one with the programs and rows that needed it, and the largest difference of the
refined rows' (y, p) between the first way and the gathered one.
"""

import argparse
import dataclasses
import json
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from landing_jax import Status  # noqa: E402
from landing_jax.models import sample_initial_states  # noqa: E402
from landing_jax.pipeline import default_execution, default_problem, default_warm_start  # noqa: E402
from landing_jax.pipeline._solve import Stages  # noqa: E402
from landing_jax.pipeline._stages import LandingPipeline  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--n", type=int, default=256)
    parser.add_argument("--seed", type=int, default=5207)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    execution = default_execution()
    stages = {}
    for fraction in (0.125, 1.0):
        warm = dataclasses.replace(default_warm_start(), refine_fraction=fraction)
        pipeline = LandingPipeline(default_problem(), warm, execution.linear_solver, execution.compaction)
        stages[fraction] = Stages(pipeline, execution, jnp.float64)
        for name in ("front", "refine"):
            stages[fraction].programs[name].compile()
    base, rows = stages[1.0], stages[1.0].rows
    x0 = np.asarray(sample_initial_states(jax.random.key(args.seed), args.n))
    budget = np.full(rows, base.full_budget, np.int32)
    cands = [jax.tree.map(np.asarray, base.front(x0[s : s + rows], np.zeros(rows, np.int32), budget))
             for s in range(0, args.n, rows)]
    need = [c for c in cands if np.any(c.status == Status.TOLERANCE_NOT_MET)]
    ways = {
        "each program, 0.125 at a time": lambda: [stages[0.125].programs["refine"](stages[0.125].search, c)
                                                  for c in need],
        "each program, all at once": lambda: [base.programs["refine"](base.search, c) for c in need],
        "gathered": lambda: base._refine_packed(need, workers=1),
    }
    out = {}
    for r in range(args.repeats):
        for name, way in ways.items():
            start = time.perf_counter()
            out[name] = [jax.tree.map(np.asarray, c) for c in way()]
            print(json.dumps({"way": name, "round": r, "seconds": round(time.perf_counter() - start, 3)}), flush=True)
    first, gathered = out["each program, 0.125 at a time"], out["gathered"]
    diff = max(float(np.max(np.abs(a.y - b.y), initial=0.0)) for a, b in zip(first, gathered))
    diff_p = max(float(np.max(np.abs(a.p - b.p), initial=0.0)) for a, b in zip(first, gathered))
    same_status = all(np.array_equal(a.status, b.status) for a, b in zip(first, gathered))
    print(json.dumps({"programs": len(cands), "programs_needing": len(need),
                      "rows_needing": int(sum(np.sum(c.status == Status.TOLERANCE_NOT_MET) for c in need)),
                      "max_abs_diff_y": diff, "max_abs_diff_p": diff_p, "same_status": same_status}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
