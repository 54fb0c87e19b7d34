"""Which extremal each way of solving reaches, per state: the data of the cheapest-extremal study.

    python experiments/studies/cheapest_extremal.py --n 512 --seed 2901 --out results/ce_2901.npz

On `--n` uniform states of S0 (or `--set outside`: angular rates, tilt to pi/3, altitude to
150 m) it runs, per state and saving after each stage:
1. the fast path's first solve (the nearest library landing, 4 starts);
2. the fast path's second solve on **every** row, from the landings that turn the other way;
3. the full pipeline (`library=None`: six candidate homotopies from the origin).
For each it stores success, cost, t_f, the yaw turn psi(t_f) - psi(0) and the kept candidate.
Read the file with `cheapest_extremal_report.py`.
"""

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import landing_jax  # noqa: E402
from landing_jax.models.quadrotor import INITIAL_SET_BOUNDS, sample_initial_states  # noqa: E402
from landing_jax.pipeline._cascade import _stage, second_solve  # noqa: E402
from landing_jax.pipeline._pipeline import _resolve_pipeline  # noqa: E402

OUTSIDE = INITIAL_SET_BOUNDS.copy()
OUTSIDE[0:2] = [-20.0, 20.0]
OUTSIDE[2] = [10.0, 150.0]
OUTSIDE[3:6] = [-1.0, 1.0]
OUTSIDE[6:8] = [-np.pi / 3, np.pi / 3]
OUTSIDE[9:12] = [-0.5, 0.5]


def summary(sol, prefix):
    s = np.asarray(sol.success)
    x = np.asarray(sol.x)
    return {f"{prefix}_success": s, f"{prefix}_cost": np.asarray(sol.cost), f"{prefix}_tf": np.asarray(sol.tf),
            f"{prefix}_turn": np.where(s, x[:, -1, 8] - x[:, 0, 8], np.nan),
            f"{prefix}_candidate": np.asarray(sol.candidate), f"{prefix}_status": np.asarray(sol.status)}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--n", type=int, default=512)
    parser.add_argument("--seed", type=int, default=2901)
    parser.add_argument("--set", default="s0", choices=["s0", "outside"])
    parser.add_argument("--chunk", type=int, default=256, help="rows per fast-path program")
    parser.add_argument("--full-chunk", type=int, default=64, help="rows per full-pipeline call")
    parser.add_argument("--skip-full", action="store_true")
    parser.add_argument("--out", default="results/ce.npz")
    args = parser.parse_args(argv)
    bounds = INITIAL_SET_BOUNDS if args.set == "s0" else OUTSIDE
    x0 = np.asarray(sample_initial_states(jax.random.key(args.seed), args.n, bounds))
    pipeline = _resolve_pipeline(None, {})
    every = dataclasses.replace(pipeline, warm_other_way=0.0)
    out = {"x0": x0}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    rows = {}
    t0 = time.perf_counter()
    for start in range(0, args.n, args.chunk):
        sub = landing_jax.pipeline.pad_rows(x0[start : start + args.chunk], args.chunk)
        first = _stage(pipeline, sub, True, None)
        idx, second = second_solve(every, sub, first)
        part = summary(first, "first")
        sec = {k.replace("first", "second"): np.full_like(v, np.nan if v.dtype.kind == "f" else -1)
               for k, v in part.items()}
        if second is not None:
            s2 = summary(second, "second")
            for k in sec:
                sec[k][idx] = s2[k][: idx.size]
        part.update(sec)
        n_keep = min(args.chunk, args.n - start)
        for k, v in part.items():
            rows.setdefault(k, []).append(v[:n_keep])
        print(f"fast rows {start + n_keep}/{args.n}  {time.perf_counter() - t0:.0f} s", flush=True)
    out.update({k: np.concatenate(v) for k, v in rows.items()})
    out["fast_seconds"] = time.perf_counter() - t0
    np.savez(args.out, **out)
    if args.skip_full:
        return 0
    rows = {}
    t0 = time.perf_counter()
    for start in range(0, args.n, args.full_chunk):
        sol = landing_jax.solve(x0[start : start + args.full_chunk], library=None)
        for k, v in summary(sol, "full").items():
            rows.setdefault(k, []).append(v)
        done = {k: np.concatenate(v) for k, v in rows.items()}
        np.savez(args.out, **out, **done, full_rows=start + sol.success.shape[0])
        print(f"full rows {start + sol.success.shape[0]}/{args.n}  {time.perf_counter() - t0:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
