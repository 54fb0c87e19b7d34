"""Where the fast path's time goes, and what each of the cheapest-extremal check's pairs buys
(issue 29's speed goal; docs/history.md, section 20).

    python experiments/studies/check_profile.py ce_2907.npz ce_2908.npz ce_2916.npz

On the states of each study written by `cheapest_extremal.py`, in one process: `landing_jax.solve`
with a recorder given to the cascade's fast path (`_cascade.fast_path(..., record=)`: the
first solve, the check's first round, its second round) that times each part and keeps every
(row, class) pair of the first round. Per study, one JSON object:

- `seconds`: the whole call, and the first solve, the first round and the second round (the
  first study of a process loads or compiles the programs inside the first solve);
- `groups`: the first round's pairs by the rule that asks for them (the kept extremal's turn:
  `failed`, `far` above `turn`, `wide` above `mirror`; else `small_late` and `small_on_time` by
  the t_f rule) and the class they start from: pairs, share solved, mean trials of the solved
  and failed ones, and the pairs that found the extremal kept in the end more than 1e-4 cheaper
  than the first (`paid`), with their trials;
- `cut`: for a trial budget T below the shipped one, on the pairs of the `wide` and
  `small_on_time` groups only, and on every pair: the rows whose extremal after the first round
  would cost more than 1e-4 more (a march that reached x0 within T trials is the same march with
  a budget of T), and the share of the first round's trials saved.
"""

import argparse
import json
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import landing_jax  # noqa: E402
from landing_jax._status import Status  # noqa: E402
from landing_jax.pipeline import _cascade as cascade  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("studies", nargs="+")
    args = parser.parse_args(argv)
    rec = {}
    shipped = cascade.fast_path

    def record(part, e, **values):
        now = time.perf_counter()
        rec[f"{part}_s"], rec["t"] = now - rec["t"], now
        if part == "first":
            rec["first"] = {k: v.copy() for k, v in e.items()}
        elif part == "first_round":
            rec.update(rows=values["rows"], turn=values["turn"], other=values["other"], after=e["cost"].copy())
        else:
            rec["second_pairs"] = int(values["rows"].size)

    def fast_path(stages, x0, execution, check, tf_pred, far_ratio=None):
        rec.update(t=time.perf_counter(), check=check, tf_pred=np.asarray(tf_pred), second_round_s=0.0,
                   second_pairs=0)
        return shipped(stages, x0, execution, check, tf_pred, far_ratio, record=record)

    # The shipped fast path with a recorder (the cascade looks it up at call time).
    cascade.fast_path = fast_path
    for study in args.studies:
        x0 = np.load(study)["x0"]
        n = x0.shape[0]
        t = time.perf_counter()
        sol = landing_jax.solve(x0)
        jax.block_until_ready(sol.cost)
        total = time.perf_counter() - t
        first, rows, turn, other, check = rec["first"], rec["rows"], rec["turn"], rec["other"], rec["check"]
        final = np.asarray(sol.cost)
        ok1 = first["status"][:n] == Status.SUCCESS
        size = np.abs(first["turn"][:n])[rows]
        late = first["p"][:n, 0][rows] > rec["tf_pred"][:n][rows]
        group = np.where(~ok1[rows], "failed", np.where(size > check.turn, "far", np.where(
            size > check.mirror, "wide", np.where(late, "small_late", "small_on_time"))))
        solved = np.isin(other["status"], cascade.DONE)  # KNOWN_EXTREMAL: reached the row's own
        steps, cost, c0 = other["homotopy_steps"], other["cost"], first["cost"][:n][rows]
        gain = np.where(solved, (c0 - cost) / c0, -np.inf)
        paid = solved & (gain > 1e-4) & (np.abs(cost - final[rows]) <= 1e-12 * final[rows])
        groups = []
        for g in ("failed", "far", "wide", "small_late", "small_on_time"):
            for c in np.unique(turn):
                m = (group == g) & (turn == c)
                if m.any():
                    mean = lambda a: round(float(a.mean()), 1) if a.size else None
                    groups.append({"group": g, "class": int(c), "pairs": int(m.sum()),
                                   "solved": round(float(solved[m].mean()), 2),
                                   "trials_solved": mean(steps[m & solved]), "trials_failed": mean(steps[m & ~solved]),
                                   "paid": int(np.sum(m & paid)), "paid_trials": steps[m & paid].tolist()})
        after = rec["after"][:n]
        rare = (group == "wide") | (group == "small_on_time")
        cut = []
        for budget in (12, 10, 8):
            for name, mask in (("wide_and_small_on_time", rare), ("all", np.ones_like(rare))):
                keep = solved & ~(mask & (steps > budget))
                best = np.where(ok1, first["cost"][:n], np.inf)
                np.minimum.at(best, rows[keep], cost[keep])
                worse = np.flatnonzero(best > after * (1 + 1e-4))
                saved = np.sum(np.where(mask, np.maximum(steps - budget, 0), 0)) / steps.sum()
                cut.append({"trials": budget, "pairs": name, "rows_worse": worse.tolist(),
                            "trials_saved": round(float(saved), 3)})
        print(json.dumps({"study": study, "seconds": {"all": round(total, 1), "first": round(rec["first_s"], 1),
                                                      "first_round": round(rec["first_round_s"], 1),
                                                      "second_round": round(rec["second_round_s"], 1)},
                          "pairs": int(rows.size), "second_round_pairs": rec["second_pairs"],
                          "groups": groups, "cut": cut}), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
