"""What the cheapest-extremal check's marches reach, and what their final solves cost
(issue 29; docs/history.md, 21).

    python experiments/studies/check_marches.py --n 512 --seed 3902
    python experiments/studies/check_marches.py --n 256 --seed 3901 --time 2

On `--n` uniform S0 states of `--seed` (this study's own seeds), in one process:
`landing_jax.solve` with the check's screen off (so that every pair that reaches x0 is solved on
the final mesh) and a recorder on the cascade's fast path, which keeps the first solve's
extremals and the first round's (row, class) pairs with their extremals. Then the same pairs,
in the same 32-row sub-batches, through the `front` stage stopped after its warm march (the
final solve replaced, while tracing, by the march's own end: its t_f, lambda(0) and cost on the
march's nodes). One JSON object:

- `pairs`, `failed`, and of the pairs that reached x0, those whose final solve gave the row's
  own extremal again (`own`: lambda(0) within 1e-6 of the row's) and those that gave another
  (`other`, and `other_cheaper`: by more than 1e-4);
- for each kind, the largest (`own`) or smallest (`other`) relative distance of the march's end
  to the row's extremal, in lambda(0) and in t_f: how far apart `_stages.SAME_EXTREMAL` must
  tell them;
- the march's cost against the final solve's (relative, its range), and how many pairs a cost
  margin of 0.5%, 1% and 2% over the row's would screen;
- with `--time R`: R runs in turn of the shipped `front` program and of the march alone on the
  pairs' sub-batches, in seconds.
"""

import argparse
import json
import time

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import landing_jax  # noqa: E402
from landing_jax._status import Status  # noqa: E402
from landing_jax.bvp._collocation import _rhs_on  # noqa: E402
from landing_jax.models.quadrotor import sample_initial_states  # noqa: E402
from landing_jax.ocp import LandingArgs, path_cost  # noqa: E402
from landing_jax.pipeline import ExtremalCheck, WarmStart  # noqa: E402
from landing_jax.pipeline import _cascade as cascade  # noqa: E402
from landing_jax.pipeline._stages import LandingPipeline, _free_bvp  # noqa: E402


class _End(eqx.Module):
    status: jax.Array  # what `front` marks (nothing: its `own` is None here)
    reached: jax.Array
    tf: jax.Array
    lam0: jax.Array
    cost: jax.Array


def _march_end(self, x0, in_status, guess, reached, march_x0, cand_tf, *rest):
    # In place of `_final_solve` while `march_only` is traced: the march's end (guess is on the
    # final mesh by Hermite interpolation of the march's nodes; the cost from it).
    free = _free_bvp(self.problem.model)
    tf = guess.p[:, 0]
    f = jax.vmap(_rhs_on, in_axes=(None, 0, 0, 0, 0))(free, guess.tau, guess.y, guess.p, LandingArgs(march_x0, tf))
    cost = jax.vmap(path_cost, in_axes=(None, 0, 0, 0, 0))(free.pmp, guess.tau, guess.y, f, tf)
    return _End(jnp.zeros(reached.shape, jnp.int32), reached, tf, guess.y[:, 0, 12:], cost)


@eqx.filter_jit
def march_only(pipeline, x0, turn, budget):
    shipped = LandingPipeline._final_solve
    LandingPipeline._final_solve = _march_end
    try:
        return pipeline.front(x0, turn, budget)
    finally:
        LandingPipeline._final_solve = shipped


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--n", type=int, default=512)
    parser.add_argument("--seed", type=int, default=3902)
    parser.add_argument("--time", type=int, default=0, help="timed runs in turn of front and the march alone")
    args = parser.parse_args(argv)
    x0 = np.asarray(sample_initial_states(jax.random.key(args.seed), args.n))
    rec, shipped = {}, cascade.fast_path

    def record(part, e, **values):
        if part == "first":
            rec["first"] = {k: v.copy() for k, v in e.items()}
        elif part == "first_round":
            rec.update(rows=values["rows"], turn=values["turn"], budget=values["budget"], other=values["other"])

    def fast_path(stages, x0, execution, check, tf_pred, far_ratio=None):
        rec["stages"] = stages
        return shipped(stages, x0, execution, check, tf_pred, far_ratio, record=record)

    cascade.fast_path = fast_path  # the cascade looks it up at call time
    jax.block_until_ready(landing_jax.solve(x0, warm_start=WarmStart(check=ExtremalCheck(skip_known=False))).cost)
    stages, rows, first, other = rec["stages"], rec["rows"], rec["first"], rec["other"]
    size, n = stages.rows, rec["rows"].size
    pad = -n % size
    xs = np.concatenate([x0[rows], np.full((pad, 12), np.nan)])
    turn = np.concatenate([rec["turn"], np.zeros(pad, np.int32)])
    budget = np.concatenate([rec["budget"], np.zeros(pad, np.int32)])
    chunks = [(xs[s : s + size], turn[s : s + size], budget[s : s + size]) for s in range(0, xs.shape[0], size)]
    ends = [march_only(stages.search, *c) for c in chunks]
    end = {k: np.concatenate([np.asarray(getattr(e, k)) for e in ends])[:n] for k in ("reached", "tf", "lam0", "cost")}

    own_lam, own_tf, own_cost = first["y"][rows, 0, 12:], first["p"][rows, 0], first["cost"][rows]
    rel = lambda a, b: np.linalg.norm(np.atleast_2d((a - b).T).T, axis=-1) / np.linalg.norm(np.atleast_2d(b.T).T,
                                                                                              axis=-1)
    solved = other["status"] == Status.SUCCESS
    first_ok = first["status"][rows] == Status.SUCCESS
    reached = end["reached"] & first_ok
    final_dist = rel(other["y"][:, 0, 12:], own_lam)
    own = reached & solved & (final_dist < 1e-6)
    another = reached & solved & (final_dist >= 1e-6)
    d_lam, d_tf = rel(end["lam0"], own_lam), np.abs(end["tf"] - own_tf) / own_tf
    gain = (own_cost - other["cost"]) / own_cost
    march_err = (end["cost"] - other["cost"]) / other["cost"]
    excess = (end["cost"] - own_cost) / own_cost
    fmt = lambda v: float(f"{v:.3g}")
    out = {"n": args.n, "seed": args.seed, "pairs": int(n), "failed": int(np.sum(~end["reached"])),
           "reached_unsolved": int(np.sum(reached & ~solved)),
           "own": int(own.sum()), "own_max_dist_lam0": fmt(d_lam[own].max()), "own_max_dist_tf": fmt(d_tf[own].max()),
           "other": int(another.sum()), "other_cheaper": int(np.sum(another & (gain > 1e-4))),
           "other_min_dist_lam0": fmt(d_lam[another].min()), "other_min_dist_tf": fmt(d_tf[another].min()),
           "march_cost_error": [fmt(march_err[reached & solved].min()), fmt(march_err[reached & solved].max())],
           "cost_margin_screens": {str(m): int(np.sum(another & (excess > m))) for m in (0.005, 0.01, 0.02)}}
    if args.time:
        front = stages.programs["front"]
        nan_own = np.full((size, 13), np.nan)
        timed = {"front": [], "march_only": []}
        for _ in range(args.time):
            for name, run in (("front", lambda c: front(stages.search, *c, nan_own)),
                              ("march_only", lambda c: march_only(stages.search, *c))):
                t = time.perf_counter()
                for c in chunks:
                    jax.block_until_ready(run(c))
                timed[name].append(round(time.perf_counter() - t, 2))
        out["seconds"] = timed
    print(json.dumps(out), flush=True)


if __name__ == "__main__":
    main()
