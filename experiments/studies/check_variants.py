"""Variants of the cheapest-extremal check on the states of a cheapest-extremal study (docs/history.md,
section 16; docs/results.md, "The cheapest extremal").

    python experiments/studies/cheapest_extremal.py --n 1000 --seed 2905 --ways shipped,full --out ce_2905.npz
    python experiments/studies/check_variants.py ce_2905.npz '{"tf_margin": 0.15}' '{"tf_margin": 0.0}'

Each variant is a JSON object of `ExtremalCheck` fields (null for None), and optionally
`"warm"`: an object of other `WarmStart` fields, e.g. `'{"warm": {"nodes": 31}}'`. In one
process, per variant: the study's states through
`landing_jax.solve(x0, warm_start=WarmStart(check=ExtremalCheck(**variant), **warm))`, every
success checked by `landing_jax.verify` (its segment defects' median, 99th percentile and
largest reported too), the successes the fast path solved, and the rows costlier by more than
1e-4 (relative) than the cheapest verified extremal of the study's `shipped` and `full` rows and
the variant's own. One JSON line per variant, with the seconds it took (the first variant of a
process compiles; compare times within one process).
"""

import argparse
import json
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import landing_jax  # noqa: E402
from landing_jax.pipeline import ExtremalCheck, WarmStart  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("study", help="an .npz written by cheapest_extremal.py with --ways shipped,full")
    parser.add_argument("variants", nargs="+", help='ExtremalCheck fields as JSON, e.g. \'{"tf_margin": 0.0}\'')
    parser.add_argument("--rel", type=float, default=1e-4)
    args = parser.parse_args(argv)
    data = np.load(args.study)
    x0 = data["x0"]
    known = np.min(np.stack([np.where(data[f"{w}_verified"], data[f"{w}_cost"], np.inf)
                             for w in ("shipped", "full")]), axis=0)
    for text in args.variants:
        fields = json.loads(text)
        check = {k: v for k, v in fields.items() if k != "warm"}
        start = time.perf_counter()
        sol = landing_jax.solve(x0, warm_start=WarmStart(check=ExtremalCheck(**check), **fields.get("warm", {})))
        jax.block_until_ready(sol.cost)
        seconds = time.perf_counter() - start
        report = landing_jax.verify(sol)
        ok = np.asarray(sol.success) & np.asarray(report.passed)
        defect = np.asarray(report.defect)[np.asarray(sol.success)]
        cost = np.where(ok, np.asarray(sol.cost), np.inf)
        best = np.minimum(known, cost)
        excess = (cost - best) / best
        rows = np.flatnonzero(ok & (excess > args.rel))
        print(json.dumps({"variant": fields, "seconds": round(seconds, 1), "verified": int(ok.sum()),
                          "fast_path": int(np.sum(np.asarray(sol.fast_path) & np.asarray(sol.success))),
                          "defect_p50_p99_max": [float(f"{q:.3g}") for q in np.quantile(defect, [0.5, 0.99, 1.0])],
                          "costlier": rows.tolist(), "excess": [round(float(e), 5) for e in excess[rows]],
                          "cheaper_than_known": int(np.sum(cost < known * (1 - args.rel)))}), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
