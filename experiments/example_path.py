"""The paper's Fig. 1: one optimal landing, as a 3D path, p(t), eta(t) and the rotor thrusts.

    python experiments/example_path.py --index 0

Solves reference state `--index` of tests/data/reference_solutions.npz (made by
experiments/make_test_data.py; or `--x0` given as 12 numbers) with the shipped pipeline, writes
results/example/path.png and path.csv (t, x, u, thrust), and prints one JSON line with t_f,
cost, status and the independent verification numbers.
"""

import argparse
import csv
import json
import sys
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import landing_jax  # noqa: E402
from landing_jax.models.quadrotor import STATE_NAMES  # noqa: E402

REFERENCE = Path(__file__).resolve().parents[1] / "tests" / "data" / "reference_solutions.npz"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--index", type=int, default=0, help="reference state to solve")
    parser.add_argument("--x0", type=float, nargs=12, default=None, help="or an explicit x0")
    parser.add_argument("--out", default="results/example")
    args = parser.parse_args(argv)
    if args.x0 is not None:
        x0 = np.asarray(args.x0)
    else:
        with np.load(REFERENCE) as ref:
            x0 = ref["x0"][args.index]
    sol = landing_jax.solve(x0)
    check = landing_jax.verify(sol)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t, x, u, thrust = (np.asarray(a)[0] for a in (sol.t, sol.x, sol.u, sol.thrust))
    with open(out / "path.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["t", *STATE_NAMES, "T", "tau_x", "tau_y", "tau_z", "F1", "F2", "F3", "F4"])
        writer.writerows(np.column_stack([t, x, u, thrust]).tolist())
    summary = dict(x0=x0.tolist(), success=bool(sol.success[0]), status=sol.reasons[0],
                   tf=float(sol.tf[0]), cost=float(sol.cost[0]), defect=float(check.defect[0]),
                   landing_error=float(check.landing_error[0]), cost_rel_gap=float(check.cost_rel_gap[0]))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(12, 3.6))
    ax = fig.add_subplot(1, 4, 1, projection="3d")
    ax.plot(x[:, 0], x[:, 1], x[:, 2])
    ax.scatter(*x[0, :3], color="g", label="start")
    ax.scatter(0, 0, 0, color="r", label="pad")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_zlabel("z")
    ax.legend(fontsize=7)
    for k, (cols, title) in enumerate([((0, 1, 2), "position p(t) [m]"), ((6, 7, 8), "attitude eta(t) [rad]")]):
        a = fig.add_subplot(1, 4, k + 2)
        for c in cols:
            a.plot(t, x[:, c], label=STATE_NAMES[c])
        a.set_xlabel("t [s]")
        a.set_title(title, fontsize=9)
        a.legend(fontsize=7)
    a = fig.add_subplot(1, 4, 4)
    a.plot(t, thrust)
    a.set_xlabel("t [s]")
    a.set_title("rotor thrusts [N]", fontsize=9)
    fig.suptitle(f"t_f* = {summary['tf']:.2f} s, cost {summary['cost']:.3f}", fontsize=10)
    fig.tight_layout()
    fig.savefig(out / "path.png", dpi=110)
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
