"""Regrouping the warm marches' running rows of several programs between segments: tried, not
adopted (docs/history.md 24; issue 27).

The code it measures is not in the library: `regroup_marches_5870203.patch` splits `front` into
three programs (`march_begin`, `march`: the march's trips while more than a count of its rows
run, `march_end`) and adds `Execution.regroup` and a host driver (`_regroup.run_regrouped`)
that gathers the running rows of every program into full ones between segments. Apply it to
5870203 and run this file there, with one host worker and then two:

    git worktree add ../rg 5870203 && cd ../rg && git apply experiments/studies/regroup_marches_5870203.patch
    cp <main>/landing_jax/bvp/_staircase_kernel.{so,json} landing_jax/bvp/
    PYTHONPATH=. python <main>/experiments/studies/regroup_marches.py 1
    PYTHONPATH=. python <main>/experiments/studies/regroup_marches.py 2

On 256 S0 states (its own seed), each way in turn, three times: the marches from any library
landing with the full trial budget (turn 0), and from the far-right class with the check's
budget of 16 trials (turn 2, where about a quarter of the rows fail and run all 16), with no
regrouping, and regrouped at a share of 0.5 and of 0.25. Prints each run's seconds (and the
march program's), then the means.
"""

import collections
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from landing_jax.pipeline._regroup import Regroup  # noqa: E402  (the patch's)

from landing_jax.models.quadrotor import sample_initial_states  # noqa: E402
from landing_jax.pipeline import (  # noqa: E402
    _programs,  # noqa: E402
    default_execution,
    default_problem,
    default_warm_start,
)
from landing_jax.pipeline._solve import Stages  # noqa: E402
from landing_jax.pipeline._stages import LandingPipeline  # noqa: E402


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    n, workers = 256, int(argv[0])
    x0 = np.asarray(sample_initial_states(jax.random.PRNGKey(4411), n))
    seconds, calls = collections.defaultdict(float), collections.Counter()
    call = _programs.Program.__call__

    def timed(self, *args, **kw):
        start = time.perf_counter()
        out = call(self, *args, **kw)
        seconds[self.name] += time.perf_counter() - start
        calls[self.name] += 1
        return out

    _programs.Program.__call__ = timed
    execution = default_execution()
    pipeline = LandingPipeline(default_problem(), default_warm_start(), execution.linear_solver,
                               execution.compaction)
    stages = Stages(pipeline, execution, jnp.float64)
    for name in ("march_begin", "march", "march_end", "assess", "refine"):
        stages.programs[name].compile()
    runs = collections.defaultdict(list)
    for _ in range(3):
        for way, regroup in (("none", None), ("r0.5", Regroup(0.5)), ("r0.25", Regroup(0.25))):
            for turn, budget in ((0, stages.full_budget), (2, 16)):
                seconds.clear()
                calls.clear()
                start = time.perf_counter()
                stages.warm_rows(x0, np.full(n, turn, np.int32), np.full(n, budget, np.int32),
                                 np.full((n, 13), np.nan), workers, regroup)
                runs[way, turn].append(time.perf_counter() - start)
                print(way, turn, round(runs[way, turn][-1], 2), "march", round(seconds["march"], 2),
                      calls["march"], flush=True)
    print({f"{way} turn {turn}": round(float(np.mean(v)), 2) for (way, turn), v in runs.items()})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
