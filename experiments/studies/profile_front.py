"""The fast path's front program run over and over, for a profiler (issue 27).

    perf record -F 499 -o front.perf python experiments/studies/profile_front.py 3
    perf report -i front.perf --no-children --sort dso          # then --sort dso,symbol

Loads (or compiles, then run it again) the shipped front program of `Execution.rows` rows and
runs it `repeats` times over 128 S0 states of its own seed, from the far-right landings with
the cheapest-extremal check's budget of 16 trials (the check's marches are most of a batch's
time, docs/history.md 20.1). Prints the seconds of the runs.
"""

import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from landing_jax.models import sample_initial_states  # noqa: E402
from landing_jax.pipeline import default_execution, default_problem, default_warm_start  # noqa: E402
from landing_jax.pipeline._solve import Stages  # noqa: E402
from landing_jax.pipeline._stages import LandingPipeline  # noqa: E402


def main(argv=None):
    repeats = int((sys.argv[1:] if argv is None else argv)[0])
    execution = default_execution()
    pipeline = LandingPipeline(default_problem(), default_warm_start(), execution.linear_solver, execution.compaction)
    stages = Stages(pipeline, execution, jnp.float64)
    stages.programs["front"].compile()
    rows = stages.rows
    x0 = np.asarray(sample_initial_states(jax.random.PRNGKey(4411), 128))
    turn, budget = np.full(rows, 2, np.int32), np.full(rows, 16, np.int32)
    start = time.perf_counter()
    for _ in range(repeats):
        for s in range(0, 128, rows):
            stages.programs["front"](stages.search, x0[s : s + rows], turn, budget, np.full((rows, 13), np.nan))
    print(f"{repeats} x 128 states: {time.perf_counter() - start:.2f} s", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
