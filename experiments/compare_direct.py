"""Compare the indirect pipeline's costs with the best a direct method (CasADi + IPOPT) finds.

    OMP_NUM_THREADS=1 python experiments/compare_direct.py --ours results/final/paths.csv --n 30

`--ours` is either the CSV of experiments/final_pipeline.py (results/final/paths.csv: the 12
state columns, success, tf, cost) or an .npz written by `python -m landing_jax solve` (keys x0,
success, tf, cost); the first `--n` states are compared. For each state the direct method
(`landing_jax.baselines.casadi_direct.best_direct`, Hermite-Simpson with `--n-intervals`
intervals) is started from several guesses, with the t_f guess our t_f where we solved, else
1.395 + 2.697 sqrt(z0), and its cheapest success is kept. The relative excess of ours is
(ours - direct) / direct: above zero (beyond the discretisation errors, about 1e-6 at N = 100)
our extremal is not the best local optimum the direct method found.

Writes results/direct/compare.csv (one row per state) and results/direct/compare.png (ours vs
direct cost, and the relative excess per state); the last printed line is one JSON object.
"""

import argparse
import csv
import json
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from landing_jax.baselines.casadi_direct import DEFAULT_GUESSES, best_direct  # noqa: E402
from landing_jax.models.quadrotor import STATE_NAMES  # noqa: E402


def tf_fit(x0: np.ndarray) -> float:
    """The t_f guess of a least-squares fit over S0 (rmse about 0.85 s), from the altitude."""
    return 1.395 + 2.697 * np.sqrt(max(float(x0[2]), 0.0))


def load_ours(path: Path, n: int) -> dict[str, np.ndarray]:
    """Return the first `n` states' x0 (n, 12), success (n,), tf (n,), cost (n,) from a
    paths.csv or a `python -m landing_jax solve` .npz."""
    if path.suffix == ".npz":
        with np.load(path) as data:
            return {k: np.asarray(data[k][:n]) for k in ("x0", "success", "tf", "cost")}
    with open(path, newline="") as f:
        rows = [row for _, row in zip(range(n), csv.DictReader(f))]
    return {
        "x0": np.array([[float(r[name]) for name in STATE_NAMES] for r in rows]),
        "success": np.array([r["success"].strip().lower() == "true" for r in rows]),
        "tf": np.array([float(r["tf"]) for r in rows]),
        "cost": np.array([float(r["cost"]) for r in rows]),
    }


def n_distinct(costs, rtol: float = 1e-6) -> int:
    """Number of distinct values in `costs` (values within `rtol` relative count as one)."""
    distinct: list[float] = []
    for c in sorted(costs):
        if not distinct or c > distinct[-1] * (1.0 + rtol):
            distinct.append(c)
    return len(distinct)


def compare_one(x0, ours_success, ours_tf, ours_cost, guesses, n_intervals) -> dict:
    """Return one CSV row: ours, the best direct attempt, every attempt's cost, the excess."""
    tf_guess = float(ours_tf) if ours_success and np.isfinite(ours_tf) else tf_fit(x0)
    t = time.perf_counter()
    result = best_direct(x0, tf_guess, guesses=guesses, n_intervals=n_intervals)
    wall = time.perf_counter() - t
    best = result.best
    both = bool(ours_success) and best is not None
    row = dict(
        ours_success=bool(ours_success), ours_tf=float(ours_tf), ours_cost=float(ours_cost),
        tf_guess=tf_guess, direct_success=best is not None,
        direct_cost=best.cost if best else float("nan"),
        direct_tf=best.tf if best else float("nan"),
        direct_guess=best.guess if best else "",
        direct_dpsi=best.x[-1, 8] - best.x[0, 8] if best else float("nan"),
        rel_excess=(float(ours_cost) - best.cost) / best.cost if both else float("nan"),
        direct_wall_s=wall, direct_iterations=sum(a.iterations for a in result.attempts),
        n_distinct_optima=n_distinct([a.cost for a in result.attempts
                                      if a.success and not a.theta_bound_active]),
    )
    row["n_theta_bound_active"] = sum(a.success and a.theta_bound_active for a in result.attempts)
    for a in result.attempts:  # every attempt, to see which extremals each guess reaches
        usable = a.success and not a.theta_bound_active
        row[f"cost_{a.guess}"] = a.cost if usable else float("nan")
        row[f"tf_{a.guess}"] = a.tf if usable else float("nan")
        row[f"dpsi_{a.guess}"] = a.x[-1, 8] - a.x[0, 8] if usable else float("nan")
    return row


def plot(rows: list[dict], path: Path) -> None:
    """Ours vs direct cost, and the relative excess of ours per state, to `path` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ours = np.array([r["ours_cost"] for r in rows])
    direct = np.array([r["direct_cost"] for r in rows])
    excess = np.array([r["rel_excess"] for r in rows])
    ok = np.isfinite(excess)
    fig, (a, b) = plt.subplots(1, 2, figsize=(9, 3.8))
    a.scatter(direct[ok], ours[ok], s=12)
    lim = [np.nanmin(direct[ok]) * 0.97, np.nanmax(direct[ok]) * 1.03] if ok.any() else [0, 1]
    a.plot(lim, lim, "k--", lw=0.8)
    a.set_xlabel("direct cost (best of the guesses)")
    a.set_ylabel("indirect pipeline cost")
    idx = np.flatnonzero(ok)
    b.scatter(idx, excess[ok], s=12)
    b.axhline(0.0, color="k", lw=0.8)
    b.set_yscale("symlog", linthresh=1e-6)
    b.set_xlabel("state index")
    b.set_ylabel("(ours - direct) / direct")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def summarise(rows: list[dict], guesses, n_intervals: int, wall: float) -> dict:
    """The JSON summary of the comparison."""
    excess = np.array([r["rel_excess"] for r in rows])
    both = np.isfinite(excess)
    direct_ok = np.array([r["direct_success"] for r in rows])
    return {
        "n": len(rows),
        "n_intervals": n_intervals,
        "n_ours_solved": int(sum(r["ours_success"] for r in rows)),
        "n_both_solved": int(both.sum()),
        "direct_success_rate": float(direct_ok.mean()),
        "max_rel_excess_of_ours": float(np.max(excess[both])) if both.any() else float("nan"),
        "min_rel_excess_of_ours": float(np.min(excess[both])) if both.any() else float("nan"),
        "n_ours_costlier_1e-4": int(np.sum(excess[both] > 1e-4)),
        "n_direct_costlier_1e-4": int(np.sum(excess[both] < -1e-4)),
        "n_attempts_on_theta_bound": int(sum(r["n_theta_bound_active"] for r in rows)),
        "median_direct_s_per_state": float(np.median([r["direct_wall_s"] for r in rows])),
        "direct_guesses": list(guesses),
        "wall_s": round(wall, 1),
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--ours", default="results/final/paths.csv")
    parser.add_argument("--n", type=int, default=30)
    parser.add_argument("--n-intervals", type=int, default=100)
    parser.add_argument("--guesses", default=",".join(DEFAULT_GUESSES),
                        help="comma-separated guess names (see casadi_direct.initial_guess)")
    parser.add_argument("--out", default="results/direct")
    args = parser.parse_args(argv)
    guesses = tuple(g.strip() for g in args.guesses.split(",") if g.strip())
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    ours = load_ours(Path(args.ours), args.n)
    start, rows = time.perf_counter(), []
    for i in range(len(ours["x0"])):
        row = {"index": i, **{k: float(v) for k, v in zip(STATE_NAMES, ours["x0"][i])}}
        row.update(compare_one(ours["x0"][i], ours["success"][i], ours["tf"][i], ours["cost"][i],
                               guesses, args.n_intervals))
        rows.append(row)
        print(f"{i}: ours {row['ours_cost']:.6f} (tf {row['ours_tf']:.3f}) direct "
              f"{row['direct_cost']:.6f} (tf {row['direct_tf']:.3f}, {row['direct_guess']}) "
              f"excess {row['rel_excess']:.2e} [{row['direct_wall_s']:.1f} s]", flush=True)
    wall = time.perf_counter() - start

    with open(out / "compare.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    try:
        plot(rows, out / "compare.png")
    except ImportError:
        print("matplotlib not installed: no plot")
    print(json.dumps(summarise(rows, guesses, args.n_intervals, wall)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
