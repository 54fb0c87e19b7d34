"""The shipped pipeline on N uniform samples of S0, every success verified independently.

    python experiments/final_pipeline.py --n 1000 --seed 2024

Every success is verified independently (`landing_jax.verify`); a success that fails is
re-solved on a twice finer mesh and counted as a failure if it fails again
(`landing_jax.pipeline.refine_unverified`, as `python -m landing_jax solve` does).

Writes results/final/paths.csv (one row per state: x0, success, status, t_f, cost, homotopy
steps, verification numbers, whether it was refined), results/final/tf_histogram.png (the paper's Fig. 4: t_f* over the
solved paths) and results/final/summary.json; the last printed line is that JSON object.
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

import landing_jax  # noqa: E402
from landing_jax.models.quadrotor import STATE_NAMES, sample_initial_states  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--n", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=2024)
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--out", default="results/final")
    parser.add_argument("--library", default="default",
                        help="library of solved landings for the fast path, or 'none'")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    x0 = np.asarray(sample_initial_states(jax.random.key(args.seed), args.n))
    options = {} if args.library == "default" else {
        "library": None if args.library == "none" else args.library}
    parts, wall = [], 0.0
    for start in range(0, args.n, args.batch):
        chunk = x0[start : start + args.batch]
        n = chunk.shape[0]
        t0 = time.perf_counter()
        sol = landing_jax.solve(chunk, **options)
        jax.block_until_ready(sol.tf)
        elapsed = time.perf_counter() - t0
        if start > 0:  # the first chunk includes compilation
            wall += elapsed
        parts.append(jax.tree.map(lambda a: np.asarray(a)[:n], sol))
        print(f"{start + n}/{args.n}: {sum(int(p.success.sum()) for p in parts)} solved", flush=True)
    solution = jax.tree.map(lambda *a: np.concatenate(a), *parts)
    first_check = landing_jax.verify(solution)
    verified_first = np.asarray(first_check.passed)[np.asarray(solution.success)]
    # Successes that fail the independent check are re-solved on a twice finer mesh; those
    # that fail again become VERIFICATION_FAILED failures (landing_jax.pipeline.refine_unverified).
    result = landing_jax.pipeline.refine_unverified(solution, first_check, **options)
    sol, check = result.solution, result.verification
    reasons = sol.reasons
    rows = []
    for i in range(args.n):
        row = {name: float(x0[i, k]) for k, name in enumerate(STATE_NAMES)}
        row.update(
            success=bool(sol.success[i]), status=reasons[i], tf=float(sol.tf[i]),
            cost=float(sol.cost[i]), homotopy_steps=int(sol.homotopy_steps[i]),
            candidate=int(sol.candidate[i]), defect=float(check.defect[i]),
            landing_error=float(check.landing_error[i]), cost_rel_gap=float(check.cost_rel_gap[i]),
            verified=bool(check.passed[i]), refined=bool(result.refined[i]),
            fast_path=bool(sol.fast_path[i]) if sol.fast_path is not None else False,
        )
        rows.append(row)
    fields = list(rows[0])
    with open(out / "paths.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)

    success = np.array([r["success"] for r in rows])
    verified = np.array([r["verified"] for r in rows])
    tf = np.array([r["tf"] for r in rows])[success]
    timed = args.n - min(args.batch, args.n)
    summary = {
        "n": args.n,
        "seed": args.seed,
        "success_rate": float(success.mean()),
        "verified_rate_of_successes": float(verified[success].mean()) if success.any() else float("nan"),
        "verified_before_refinement": f"{int(verified_first.sum())}/{verified_first.size}",
        "refined": int(result.refined.sum()),
        "fast_path_rate": float(np.mean([r["fast_path"] for r in rows])),
        "max_defect": float(np.nanmax([r["defect"] for r in rows])),
        "max_landing_error": float(np.nanmax([r["landing_error"] for r in rows])),
        "max_cost_rel_gap": float(np.nanmax([r["cost_rel_gap"] for r in rows])),
        "s_per_path_after_compile": wall / timed if timed else float("nan"),
        "tf_min": float(tf.min()), "tf_median": float(np.median(tf)), "tf_max": float(tf.max()),
        "failures": {k: int(v) for k, v in zip(*np.unique([r["status"] for r in rows if not r["success"]],
                                                           return_counts=True))},
    }
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(5, 3.5))
        ax.hist(tf, bins=30)
        ax.set_xlabel("optimal final time $t_f^*$ [s]")
        ax.set_ylabel("paths")
        ax.set_title(f"$t_f^*$ over {success.sum()} solved paths")
        fig.tight_layout()
        fig.savefig(out / "tf_histogram.png", dpi=120)
    except ImportError:
        print("matplotlib not installed: no plot")
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
