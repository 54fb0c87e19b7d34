"""Can a first-order estimate of an extra solve's cost stand in for the solve? (issue 29's
speed goal; docs/history.md, section 20.8)

    python experiments/studies/cost_estimate.py ce_2916.npz ce_2907.npz

The cheapest-extremal check solves each of its (row, class) pairs by a warm march from the
row's nearest library landings of that yaw-turn class. The value function is smooth along one
extremal branch and its gradient is the costate, so a landing of the class predicts the cost of
its branch at x0 to first order: V(x0) ~ cost_L + lambda_L(0) . (x0 - x0_L), in canonical axes
(the turn about the vertical is an exact symmetry). A pair whose estimate is well above the
row's first extremal would not pay, and need not be solved.

On the states of each study written by `cheapest_extremal.py`, in one process: `landing_jax.solve`
with a recorder given to the cascade's fast path, which keeps the check's first-round pairs and
their extremals. Per study, one JSON object: for the estimate from the nearest landing of the
class and the least over its `WarmStart.attempts` nearest, the relative error against the
pair's own cost where it was solved (quantiles, and where the branch is the landing's own: the
pair's extremal turns within 0.5 rad of the landing's), the estimated gain of the pairs that
paid (their extremal kept, more than 1e-4 cheaper than the first), and per margin m the pairs a
rule "skip where the estimate exceeds the first extremal's cost by more than m" would skip,
with the paying pairs among them.
"""

import argparse
import json

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import landing_jax  # noqa: E402
from landing_jax._status import Status  # noqa: E402
from landing_jax.models import Quadrotor  # noqa: E402
from landing_jax.pipeline import _cascade as cascade  # noqa: E402
from landing_jax.pipeline import default_warm_start  # noqa: E402
from landing_jax.warmstart._library import canonical  # noqa: E402


def estimates(library, model, x0, turn, k):
    """(P, k) first-order cost estimates from each pair's k nearest landings of its class, and
    their landings' yaw turns."""
    index = np.asarray(library.nearest(model, jnp.asarray(x0), k, False, jnp.asarray(turn)))
    xc = np.asarray(canonical(model, jnp.asarray(x0)))
    lx0 = np.asarray(library.x0, np.float64)[index]  # (P, k, 12)
    lam = np.asarray(library.y, np.float64)[index, 0, 12:]
    cost = np.asarray(library.cost, np.float64)[index]
    est = cost + np.sum(lam * (xc[:, None, :] - lx0), axis=-1)
    return est, np.asarray(library.yaw_turn, np.float64)[index]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("studies", nargs="+")
    args = parser.parse_args(argv)
    rec = {}
    shipped = cascade.fast_path

    def record(part, e, **values):
        if part == "first":
            rec["first"] = {k: v.copy() for k, v in e.items()}
        elif part == "first_round":
            rec.update(rows=values["rows"], turn=values["turn"], other=values["other"])

    def fast_path(stages, x0, execution, check, tf_pred, far_ratio=None):
        return shipped(stages, x0, execution, check, tf_pred, far_ratio, record=record)

    cascade.fast_path = fast_path  # the cascade looks it up at call time
    warm = default_warm_start()
    model = Quadrotor()
    for study in args.studies:
        x0 = np.load(study)["x0"]
        n = x0.shape[0]
        sol = landing_jax.solve(x0)
        final = np.asarray(sol.cost)
        first, rows, turn, other = rec["first"], rec["rows"], rec["turn"], rec["other"]
        est, lturn = estimates(warm.library, model, x0[rows], turn, warm.attempts)
        c0 = np.where(first["status"][:n] == Status.SUCCESS, first["cost"][:n], np.inf)[rows]
        solved = other["status"] == Status.SUCCESS
        cost = other["cost"]
        with np.errstate(invalid="ignore"):  # rows whose first solve failed: c0 = inf
            paid = solved & ((c0 - cost) / c0 > 1e-4) & (np.abs(cost - final[rows]) <= 1e-12 * final[rows])
        own = solved & (np.abs(other["turn"] - lturn[:, 0]) < 0.5)
        q = lambda a: [round(float(v), 4) for v in np.quantile(a, [0.05, 0.5, 0.95, 1.0])] if a.size else None
        out = {"study": study, "pairs": int(rows.size), "solved": int(solved.sum()), "paid": int(paid.sum())}
        for name, e in (("nearest", est[:, 0]), ("least_of_starts", est.min(axis=1))):
            rel = (e - cost) / cost
            margins = []
            for m in (0.0, 0.01, 0.02, 0.05, 0.1):
                skip = e > c0 * (1 + m)
                margins.append({"margin": m, "skipped": int(skip.sum()), "skipped_solved": int(np.sum(skip & solved)),
                                "paid_skipped": np.flatnonzero(skip & paid).tolist()})
            out[name] = {"error_solved": q(rel[solved]), "abs_error_own_branch": q(np.abs(rel[own])),
                         "paid_estimated_gain": [round(float(g), 4) for g in ((c0 - e) / c0)[paid]],
                         "margins": margins}
        print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
