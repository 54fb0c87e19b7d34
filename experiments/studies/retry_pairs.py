"""Every (row, class) solve of the cheapest-extremal check's first round, and its failed ones
solved again with more trials (docs/history.md, section 19).

    python experiments/studies/retry_pairs.py ce_2907.npz --retry 64     # and ce_2908.npz

On the states of a study written by `cheapest_extremal.py` (with `--ways shipped,full`), in one
process: `landing_jax.solve` with the cascade's fast path wrapped: the shipped first solve and
the check's first round (`extra_solves`; its second round off), then every pair that failed
solved once more with `--retry` trials, and keeps the cheapest verified extremal (the shipped second round,
`_cascade.second_round`, does not run here). Prints one JSON object: the seconds of each part,
the pairs and failed pairs, the retries solved, and the rows costlier than the study's cheapest
by more than 1e-4 before and after the retries.
"""

import argparse
import dataclasses
import json
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import landing_jax  # noqa: E402
from landing_jax._status import Status  # noqa: E402
from landing_jax.pipeline import ExtremalCheck, WarmStart  # noqa: E402
from landing_jax.pipeline import _cascade as cascade  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("study")
    parser.add_argument("--retry", type=int, default=64)
    parser.add_argument("--check", default='{"opposite": false}',
                        help="ExtremalCheck fields as JSON (default: the first round's rules before section 19)")
    args = parser.parse_args(argv)
    rec = {}
    shipped = cascade.fast_path

    def record(part, e, **values):
        now = time.perf_counter()
        rec[f"{part}_s"], rec["t"] = now - rec["t"], now
        if part == "first_round":
            rec.update(rows=values["rows"], turn=values["turn"], other=values["other"],
                       before={k: v[: rec["n"]].copy() for k, v in e.items()})

    def fast_path(stages, x0, execution, check, tf_pred, far_ratio=None):
        # The shipped first solve and first round (its second round off), then every failed
        # pair once more with --retry trials.
        rec["t"] = time.perf_counter()
        e = shipped(stages, x0, execution, dataclasses.replace(check, retry=None), tf_pred, far_ratio, record=record)
        rows, turn, other = rec["rows"], rec["turn"], rec["other"]
        failed = np.flatnonzero(~np.isin(other["status"], cascade.DONE + cascade.BAD_INPUT))
        t = time.perf_counter()
        again = cascade.run_chunks(stages.warm, x0[rows[failed]], stages.rows, execution.workers, turn[failed],
                                   np.full(failed.size, args.retry, np.int32))
        rec["retry_s"] = time.perf_counter() - t
        for c in np.unique(turn[failed]):
            mine = turn[failed] == c
            cascade.keep_cheaper(e, rows[failed][mine], {k: v[mine] for k, v in again.items()})
        rec.update(pairs=int(rows.size), failed=int(failed.size), retry_solved=int(np.sum(again["status"] == 0)))
        return e

    cascade.fast_path = fast_path  # the cascade looks it up at call time
    data = np.load(args.study)
    x0 = data["x0"]
    rec["n"] = x0.shape[0]
    known = np.min(np.stack([np.where(data[f"{w}_verified"], data[f"{w}_cost"], np.inf)
                             for w in ("shipped", "full")]), axis=0)
    t = time.perf_counter()
    sol = landing_jax.solve(x0, warm_start=WarmStart(check=ExtremalCheck(**json.loads(args.check))))
    jax.block_until_ready(sol.cost)
    total = time.perf_counter() - t
    ok = np.asarray(sol.success) & np.asarray(landing_jax.verify(sol).passed)
    best = np.minimum(known, np.where(ok, np.asarray(sol.cost), np.inf))
    costlier = lambda cost, ok_: np.flatnonzero(ok_ & ((cost - best) / best > 1e-4)).tolist()
    b = rec.pop("before")
    print(json.dumps({"seconds": round(total, 1), "first_s": round(rec["first_s"], 1),
                      "round_s": round(rec["first_round_s"], 1), "retry_s": round(rec["retry_s"], 1),
                      "pairs": rec["pairs"], "failed": rec["failed"],
                      "retry_solved": rec["retry_solved"],
                      "costlier_before_retry": costlier(b["cost"], b["status"] == Status.SUCCESS),
                      "costlier_after_retry": costlier(np.asarray(sol.cost), ok)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
