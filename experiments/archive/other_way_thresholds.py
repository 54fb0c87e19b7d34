"""Which states the second, other-way fast-path solve pays on: read off fast_path.py runs.

    python experiments/other_way_thresholds.py results/fp_ow0.json --against results/fp_default.json

For a run made with `--other-way 0` (every state solved again the other way), prints per
yaw-turn threshold how many states the second solve would run on and how many would end more
than 1e-4 (relative) above the best cost known for them (the run's two solves and the
`--against` run). With `second_trials` in the JSON (runs of this stop's fast_path.py), also
prints the warm-march trials of the second solve on the states where it found a cheaper
extremal, and on the others.
"""

import argparse
import json
import sys

import numpy as np


def _column(run, key):
    return np.array([np.nan if v is None else v for v in run[key]], float)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run")
    parser.add_argument("--against", help="another run on the same states (its costs count as known)")
    args = parser.parse_args(argv)
    run = json.load(open(args.run))
    first, turn, second = (_column(run, k) for k in ("first_cost", "first_turn", "second_cost"))
    best = np.fmin(first, second)
    if args.against:
        best = np.fmin(best, _column(json.load(open(args.against)), "cost"))
    cheaper = np.isfinite(second) & ((second - first) / first < -1e-4)
    print(f"second solve cheaper by > 1e-4 on {int(cheaper.sum())} states; their first solutions "
          f"turn {np.round(np.sort(np.abs(turn[cheaper])), 2).tolist()} rad")
    if float(run["other_way"]) == 0.0:
        for threshold in (0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0, np.inf):
            rows = ~np.isfinite(first) | (np.abs(turn) > threshold)
            cost = np.where(rows, np.fmin(first, second), first)
            above = (cost - best) / best > 1e-4
            print(f"threshold {threshold}: second solve on {int(rows.sum())} states, "
                  f"{int(above.sum())} above the best known cost by > 1e-4")
    if "second_trials" in run:
        trials = _column(run, "second_trials")
        print("second-solve trials where it was cheaper:", np.sort(trials[cheaper]).astype(int).tolist())
        other = np.isfinite(trials) & ~cheaper
        print("second-solve trials elsewhere:", np.sort(trials[other]).astype(int).tolist())
    return 0


if __name__ == "__main__":
    sys.exit(main())
