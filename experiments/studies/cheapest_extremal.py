"""Which extremal each way of solving keeps, per state: the cheapest-extremal study (issue 29).

    python experiments/studies/cheapest_extremal.py --n 1000 --seed 2902 --out results/ce_2902.npz
    python experiments/studies/cheapest_extremal.py --n 256 --seed 2903 --set outside --out results/ce_2903.npz

On `--n` uniform states of S0 (or `--set outside`: angular rates, tilt to pi/3, altitude to
150 m), through the public API only, saving after each chunk:

- `shipped`: `landing_jax.solve(x0)`, the cascade with the shipped `ExtremalCheck`;
- `before`: the cascade with the check of before issue 29 (`ExtremalCheck(turn=1.0,
  tf_margin=None)`: only rows turning more than 1 rad solved again, the other way);
- `full`: `landing_jax.solve(x0, library=None)`, the paper's homotopies from the origin alone
  (six candidates, the cheapest verified one kept);
- `verified`: `landing_jax.solve_verified(x0)` (the CLI's and the datasets' door): `shipped`,
  with every success that fails `verify` re-solved on a twice finer mesh (or failed).

Every success is checked independently (`landing_jax.verify`). The report (printed, and its
last line one JSON object) counts, per way, the rows costlier than the cheapest verified
extremal any way found by more than `--rel` (relative), the largest excess, and the share
of rows the shipped check solves again. Seeds 2902 and 2903 are this study's own; the
benchmark (seed 7) and the tests use others.
"""

import argparse
import json
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import landing_jax  # noqa: E402
from landing_jax.models.quadrotor import INITIAL_SET_BOUNDS, sample_initial_states  # noqa: E402
from landing_jax.pipeline import ExtremalCheck, WarmStart, default_problem  # noqa: E402

OUTSIDE = INITIAL_SET_BOUNDS.copy()
OUTSIDE[0:2] = [-20.0, 20.0]
OUTSIDE[2] = [10.0, 150.0]
OUTSIDE[3:6] = [-1.0, 1.0]
OUTSIDE[6:8] = [-np.pi / 3, np.pi / 3]
OUTSIDE[9:12] = [-0.5, 0.5]

WAYS = {
    "shipped": dict(),
    "before": dict(warm_start=WarmStart(check=ExtremalCheck(turn=1.0, tf_margin=None))),
    "first": dict(warm_start=WarmStart(check=None)),
    "full": dict(library=None),
    "verified": dict(),  # `landing_jax.solve_verified`: `shipped`, its unverified successes re-solved finer
}


def summary(sol, check, prefix):
    s = np.asarray(sol.success)
    x = np.asarray(sol.x)
    return {f"{prefix}_success": s, f"{prefix}_verified": s & np.asarray(check.passed),
            f"{prefix}_cost": np.asarray(sol.cost), f"{prefix}_tf": np.asarray(sol.tf),
            f"{prefix}_turn": np.where(s, x[:, -1, 8] - x[:, 0, 8], np.nan),
            f"{prefix}_fast": np.asarray(sol.fast_path), f"{prefix}_status": np.asarray(sol.status)}


def sent_on(data) -> float:
    """The share of rows the shipped check solves again, from the first solve's extremals."""
    from landing_jax.experimental import extra_solves

    e = {"status": data["first_status"], "turn": data["first_turn"], "p": data["first_tf"][:, None]}
    x0 = np.nan_to_num(data["x0"])
    tf_pred = np.asarray(default_problem().tf_predictor(x0))
    warm = WarmStart()
    far_ratio = np.asarray(warm.library.far_ratio(default_problem().model, x0))
    rows = [r for r, _ in extra_solves(warm.check, e, tf_pred, far_ratio)]
    return float(np.unique(np.concatenate(rows)).size / data["x0"].shape[0]) if rows else 0.0


def report(data, rel: float) -> dict:
    ways = [w for w in WAYS if f"{w}_cost" in data]
    cost = {w: np.where(data[f"{w}_verified"], data[f"{w}_cost"], np.inf) for w in ways}
    best = np.min(np.stack(list(cost.values())), axis=0)
    out = {"n": int(data["x0"].shape[0]), "rel": rel}
    for w in ways:
        excess = (cost[w] - best) / best
        ok = np.isfinite(cost[w])
        out[w] = {"verified": int(ok.sum()), "solved": int(data[f"{w}_success"].sum()),
                  "costlier": int(np.sum(excess[ok] > rel)),
                  "max_excess": float(np.max(excess[ok])) if ok.any() else float("nan"),
                  "rows_costlier": np.flatnonzero(ok & (excess > rel)).tolist()[:20],
                  "seconds": float(data[f"{w}_seconds"])}
    if "first_status" in data:
        out["shipped_check_sends_on"] = sent_on(data)
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--n", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=2902)
    parser.add_argument("--set", default="s0", choices=["s0", "outside"])
    parser.add_argument("--chunk", type=int, default=256)
    parser.add_argument("--ways", default=",".join(WAYS), help="comma-separated, of " + ",".join(WAYS))
    parser.add_argument("--rel", type=float, default=1e-4)
    parser.add_argument("--out", default="results/ce.npz")
    args = parser.parse_args(argv)
    bounds = INITIAL_SET_BOUNDS if args.set == "s0" else OUTSIDE
    x0 = np.asarray(sample_initial_states(jax.random.key(args.seed), args.n, bounds))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    data = {"x0": x0}
    for way in args.ways.split(","):
        rows, t0 = {}, time.perf_counter()
        for start in range(0, args.n, args.chunk):
            if way == "verified":
                result = landing_jax.solve_verified(x0[start : start + args.chunk], **WAYS[way])
                sol, check = result.solution, result.verification
            else:
                sol = landing_jax.solve(x0[start : start + args.chunk], **WAYS[way])
                check = landing_jax.verify(sol)
            for k, v in summary(sol, check, way).items():
                rows.setdefault(k, []).append(v)
            print(f"{way}: {start + sol.success.shape[0]}/{args.n}  {time.perf_counter() - t0:.0f} s", flush=True)
        data.update({k: np.concatenate(v) for k, v in rows.items()})
        data[f"{way}_seconds"] = time.perf_counter() - t0
        np.savez(out, **data)
    result = report(data, args.rel)
    for w in WAYS:
        if w in result:
            r = result[w]
            print(f"{w:8s} verified {r['verified']}/{result['n']}  costlier than the cheapest found by > "
                  f"{args.rel:g}: {r['costlier']} (max {r['max_excess']:.2e})  {r['seconds']:.0f} s")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
