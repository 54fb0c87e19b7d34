"""One state of a cheapest-extremal study solved from the library landings of every yaw-turn class.

    python experiments/studies/turn_classes.py ce_2905.npz 742      # the rows of docs/history.md, 18

Row ROW of a study written by `cheapest_extremal.py`, through the fast path's `warm` stage (the
march from the nearest landings of one `TurnClass`, the strict solve, its checks), one class per
row of one program call, at trial budgets 16 (the check's `trials`) and 64. Prints, per budget
and class, the status, cost, yaw turn and t_f, then the study's shipped and full costs.
"""

import argparse

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from landing_jax.pipeline import default_execution, default_problem, default_warm_start  # noqa: E402
from landing_jax.pipeline._solve import Stages  # noqa: E402
from landing_jax.pipeline._stages import LandingPipeline  # noqa: E402
from landing_jax.warmstart import TurnClass  # noqa: E402

CLASSES = [TurnClass.LEFT, TurnClass.RIGHT, TurnClass.LEFT_FAR, TurnClass.RIGHT_FAR, TurnClass.SMALL, TurnClass.ANY]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("study")
    parser.add_argument("row", type=int)
    args = parser.parse_args(argv)
    data = np.load(args.study)
    execution = default_execution()
    pipeline = LandingPipeline(default_problem(), default_warm_start(), execution.linear_solver, execution.compaction)
    stages = Stages(pipeline, execution, np.float64)
    rows = stages.rows
    x0 = np.repeat(data["x0"][args.row : args.row + 1], rows, axis=0)
    turn = np.zeros(rows, np.int32)
    turn[: len(CLASSES)] = CLASSES
    for budget in (16, 64):
        e = stages.warm(x0, turn, np.full(rows, budget, np.int32))
        for i, c in enumerate(CLASSES):
            print(f"budget {budget} {c.name:9s} status {int(e.status[i])} cost {float(e.cost[i]):.6f} "
                  f"turn {float(e.turn[i]):+.3f} tf {float(e.p[i, 0]):.3f}")
    print(f"study: shipped {data['shipped_cost'][args.row]:.6f} (turn {data['shipped_turn'][args.row]:+.3f}), "
          f"full {data['full_cost'][args.row]:.6f} (turn {data['full_turn'][args.row]:+.3f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
