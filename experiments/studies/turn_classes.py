"""The fast path's solve from the nearest library landings of each yaw-turn class, per state.

    python experiments/studies/turn_classes.py results/ce_2901.npz --out results/tc_2901.npz

For the states of a `cheapest_extremal.py` file, runs the fast path's first solve (4 starts)
once per class of library landings: turning less than `--small` rad in yaw either way (S),
more than that to the left (P), more than that to the right (N). Stores each class's
success, cost, t_f and yaw turn, to compare with the extremals the other ways of solving
found (`cheapest_extremal_report.py`).
"""

import argparse
import sys

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import numpy as np  # noqa: E402

from landing_jax.pipeline import pad_rows  # noqa: E402
from landing_jax.pipeline._cascade import _stage  # noqa: E402
from landing_jax.pipeline._pipeline import _resolve_pipeline  # noqa: E402


def sub_library(library, keep):
    keep = np.flatnonzero(keep)
    return eqx.tree_at(lambda lib: (lib.x0, lib.y, lib.tf, lib.cost), library,
                       (library.x0[keep], library.y[keep], library.tf[keep], library.cost[keep]))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("states")
    parser.add_argument("--small", type=float, default=2.0)
    parser.add_argument("--chunk", type=int, default=256)
    parser.add_argument("--out", default="results/tc.npz")
    args = parser.parse_args(argv)
    x0 = np.load(args.states)["x0"]
    pipeline = _resolve_pipeline(None, {})
    turn = np.asarray(pipeline.library.yaw_turn)
    classes = {"S": np.abs(turn) <= args.small, "P": turn > args.small, "N": turn < -args.small}
    out = {"x0": x0}
    for name, keep in classes.items():
        pipe = eqx.tree_at(lambda p: p.library, pipeline, sub_library(pipeline.library, keep))
        parts = []
        for start in range(0, len(x0), args.chunk):
            sub = pad_rows(x0[start : start + args.chunk], args.chunk)
            sol = _stage(pipe, sub, True, None)
            n = min(args.chunk, len(x0) - start)
            s = np.asarray(sol.success)
            x = np.asarray(sol.x)
            parts.append(dict(cost=np.asarray(sol.cost)[:n], tf=np.asarray(sol.tf)[:n],
                              turn=np.where(s, x[:, -1, 8] - x[:, 0, 8], np.nan)[:n], success=s[:n]))
            print(name, start + n, flush=True)
        for k in parts[0]:
            out[f"{name}_{k}"] = np.concatenate([p[k] for p in parts])
        np.savez(args.out, **out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
