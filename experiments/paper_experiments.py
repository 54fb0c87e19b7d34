"""Reproduce the paper's Table 1, Fig. 2 and Fig. 3 with landing_jax's batched Algorithms 1-3.

    python experiments/paper_experiments.py table1 --n 100 --seed 0
    python experiments/paper_experiments.py fig2 --n 100 --seed 0
    python experiments/paper_experiments.py fig3 --n 100 --seed 0 [--schedule geometric]
    python experiments/paper_experiments.py fig5 --n 100 --seed 1 --ks 20,60

- table1: Alg. 1 (free-time solve from the trivial path) for t_f guesses 4, 8, ..., 24, all
  guesses in one batch of n * 6 paths; the paper's Table 1 (`PAPER_TABLE1`) beside ours.
- fig2: Alg. 2 (fixed-time solve at t_f = guess, then the free-time solve from it) for t_f
  guesses 4, 8, ..., 32: the fixed-time and the free-time success rates.
- fig3: Alg. 3 (space marching in K steps at t_f = 24, then the free-time solve) for
  K in {10, 20, 40, 60}: success rate and time per path, timed after a first (compiling) call
  on the same shapes; the first call's time is reported separately.
- fig5: Alg. 3 as in fig3, with the t_f guess of each state from the constant 24, the linear
  least-squares fit or the shipped MLP, for each K: success rate and time per path. The two
  fitted predictors were trained on the dataset of seed 0 (results/dataset_128), so use
  another seed here (--seed 1) to evaluate them on states they have not seen.

States are n uniform samples of the paper's S0 (`sample_initial_states(jax.random.key(seed),
n)`). Success is strict: solver SUCCESS (Newton, collocation error, boundary residuals within
tolerance) and t_f > 0. Each subcommand writes <out>/<name>.csv (one row per t_f guess or K),
<out>/<name>_paths.csv (one row per path) and <out>/<name>.png, prints a short table, and
prints as its last line one JSON object of its numbers. Paths run in chunks of at most
`--batch` (equal sizes, the last padded with inactive paths, so one compile per program).
"""

import argparse
import csv
import json
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from landing_jax import Status  # noqa: E402
from landing_jax.bvp import CollocationSolver  # noqa: E402
from landing_jax.continuation import algorithm_1, algorithm_2, algorithm_3  # noqa: E402
from landing_jax.models import Quadrotor  # noqa: E402
from landing_jax.models.quadrotor import sample_initial_states  # noqa: E402

#: The paper's Table 1, {t_f guess: success rate} of its Alg. 1 (bvp4c from the zero path), as
#: printed in Zang et al., "A Machine Learning Enhanced Algorithm for the Optimal Landing
#: Problem", section 3.1 (Baseline method for the TPBVP), Table 1.
PAPER_TABLE1 = {4.0: 0.03, 8.0: 0.04, 12.0: 0.0, 16.0: 0.0, 20.0: 0.01, 24.0: 0.01}


# ---- helpers -----------------------------------------------------------------------------------


def parse_floats(text: str) -> list[float]:
    return [float(v) for v in text.split(",") if v.strip()]


def parse_ints(text: str) -> list[int]:
    return [int(v) for v in text.split(",") if v.strip()]


def chunks(total: int, batch: int) -> tuple[int, int]:
    """Return (number of chunks, chunk size): equal chunks of at most `batch` paths."""
    n_chunks = max(1, -(-total // batch))
    return n_chunks, -(-total // n_chunks)


def run_chunked(fn, x0: np.ndarray, tf: np.ndarray, batch: int):
    """Run fn(x0, tf, active) -> pytree of (B, ...) arrays over equal, padded chunks.

    Returns (outputs as a pytree of NumPy arrays over the real paths, wall seconds per chunk).
    """
    total = x0.shape[0]
    n_chunks, size = chunks(total, batch)
    pad = n_chunks * size - total
    x0 = np.concatenate([x0, np.repeat(x0[:1], pad, 0)])
    tf = np.concatenate([tf, np.repeat(tf[:1], pad, 0)])
    active = np.arange(n_chunks * size) < total
    outs, times = [], []
    for c in range(n_chunks):
        sl = slice(c * size, (c + 1) * size)
        t0 = time.perf_counter()
        out = fn(jnp.asarray(x0[sl]), jnp.asarray(tf[sl]), jnp.asarray(active[sl]))
        out = jax.tree_util.tree_map(np.asarray, jax.block_until_ready(out))
        times.append(time.perf_counter() - t0)
        outs.append(out)
    joined = jax.tree_util.tree_map(lambda *a: np.concatenate(a)[:total], *outs)
    return joined, times


def median(a: np.ndarray) -> float:
    return float(np.median(a)) if a.size else float("nan")


def status_counts(status: np.ndarray) -> dict[str, int]:
    if status.size == 0:
        return {}
    names, counts = np.unique([Status(int(s)).name for s in status], return_counts=True)
    return {str(n): int(c) for n, c in zip(names, counts)}


def write_csv(path: Path, rows: list[dict]):
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def sol_fields(sol) -> dict:
    """The per-path numbers kept from a BVPSolution (a pytree of arrays, for run_chunked)."""
    tf = sol.p[:, 0] if sol.p.shape[1] else jnp.full(sol.status.shape, jnp.nan)
    return dict(status=sol.status, tf=tf, iterations=sol.iterations, jacobians=sol.jacobians,
                error=sol.error)


def path_rows(x0, tf_guess, fields: dict, prefix: str = "") -> list[dict]:
    rows = []
    for i in range(x0.shape[0]):
        row = {"sample": i, "z0": float(x0[i, 2]), "tf_guess": float(tf_guess[i])}
        keys = sorted(fields, key=lambda k: (not k.endswith("status"), not k.endswith("tf")))
        for key in keys:
            v = fields[key][i]
            row[prefix + key] = Status(int(v)).name if key.endswith("status") else v.item()
        rows.append(row)
    return rows


def common(args) -> dict:
    return dict(n=args.n, seed=args.seed, nodes=args.nodes, tol=args.tol, condition=args.condition,
                batch=args.batch, jax_version=jax.__version__, device=jax.devices()[0].platform)


def figure():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def fmt_rate(r):
    return "   -  " if r is None or not np.isfinite(r) else f"{100 * r:5.1f}%"


# ---- table 1 -----------------------------------------------------------------------------------


def table1(args) -> dict:
    guesses = parse_floats(args.tf_guesses or "4,8,12,16,20,24")
    x0 = np.asarray(sample_initial_states(jax.random.key(args.seed), args.n))
    big_x0 = np.tile(x0, (len(guesses), 1))  # guess-major: rows g * n + i
    big_tf = np.repeat(np.asarray(guesses, float), args.n)
    solver, model = CollocationSolver(tol=args.tol), Quadrotor()

    def fn(x, tf, active):
        sol = algorithm_1(solver, model, x, tf, args.nodes, args.condition, args.guess,
                          active=active)
        return sol_fields(sol)

    t0 = time.perf_counter()
    out, times = run_chunked(fn, big_x0, big_tf, args.batch)
    wall = time.perf_counter() - t0
    paper = PAPER_TABLE1
    ok = out["status"] == Status.SUCCESS
    rows, rates, counts = [], [], []
    for g, guess in enumerate(guesses):
        sl = slice(g * args.n, (g + 1) * args.n)
        rate = float(ok[sl].mean())
        rates.append(rate)
        counts.append(status_counts(out["status"][sl]))
        rows.append({"tf_guess": guess, "success_rate": rate, "successes": int(ok[sl].sum()),
                     "n": args.n, "paper_success_rate": paper.get(guess, float("nan")),
                     "median_tf_of_successes": median(out["tf"][sl][ok[sl]]),
                     "status_counts": json.dumps(counts[-1])})
    out_dir = Path(args.out)
    write_csv(out_dir / "table1.csv", rows)
    write_csv(out_dir / "table1_paths.csv", path_rows(big_x0, big_tf, out))

    plt = figure()
    fig, ax = plt.subplots(figsize=(6, 3.5))
    pos = np.arange(len(guesses))
    label = f"landing_jax ({args.condition}, {args.guess} guess)"
    ax.bar(pos - 0.2, 100 * np.array(rates), 0.4, label=label)
    ax.bar(pos + 0.2, [100 * paper.get(g, np.nan) for g in guesses], 0.4, label="paper (bvp4c)")
    ax.set_xticks(pos, [f"{g:g}" for g in guesses])
    ax.set_xlabel("initial guess of $t_f$")
    ax.set_ylabel("success rate (%)")
    ax.set_title(f"Alg. 1, free-time solve from the trivial path (n = {args.n})")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out_dir / "table1.png", dpi=120)

    print(f"Table 1: Alg. 1 success rate, n = {args.n}, seed {args.seed}, {args.nodes} nodes, "
          f"tol {args.tol}, {args.condition}, {args.guess} guess; {wall:.1f} s incl. compile")
    print("t_f guess | ours   | paper  | failures")
    for guess, rate, c in zip(guesses, rates, counts):
        fails = ", ".join(f"{k} {v}" for k, v in c.items() if k != "SUCCESS")
        print(f"{guess:9g} | {fmt_rate(rate)} | {fmt_rate(paper.get(guess))} | {fails}")
    return dict(experiment="table1", **common(args), guess=args.guess, tf_guesses=guesses,
                success_rate=rates, paper_success_rate=[paper.get(g) for g in guesses],
                status_counts=counts, wall_s=wall, chunk_s=times)


# ---- figure 2 ----------------------------------------------------------------------------------


def fig2(args) -> dict:
    guesses = parse_floats(args.tf_guesses or "4,8,12,16,20,24,28,32")
    x0 = np.asarray(sample_initial_states(jax.random.key(args.seed), args.n))
    big_x0 = np.tile(x0, (len(guesses), 1))
    big_tf = np.repeat(np.asarray(guesses, float), args.n)
    solver, model = CollocationSolver(tol=args.tol), Quadrotor()

    def fn(x, tf, active):
        fixed, free = algorithm_2(solver, model, x, tf, args.nodes, args.condition, args.guess,
                                  active=active)
        f = {"fixed_" + k: v for k, v in sol_fields(fixed).items() if k != "tf"}
        f.update({"free_" + k: v for k, v in sol_fields(free).items()})
        return f

    t0 = time.perf_counter()
    out, times = run_chunked(fn, big_x0, big_tf, args.batch)
    wall = time.perf_counter() - t0
    fixed_ok = out["fixed_status"] == Status.SUCCESS
    free_ok = out["free_status"] == Status.SUCCESS
    rows, fixed_rates, free_rates, counts = [], [], [], []
    for g, guess in enumerate(guesses):
        sl = slice(g * args.n, (g + 1) * args.n)
        fixed_rates.append(float(fixed_ok[sl].mean()))
        free_rates.append(float(free_ok[sl].mean()))
        counts.append(status_counts(out["free_status"][sl][fixed_ok[sl]]))
        fixed_fail = status_counts(out["fixed_status"][sl][~fixed_ok[sl]])
        rows.append({"tf_guess": guess, "fixed_success_rate": fixed_rates[-1],
                     "free_success_rate": free_rates[-1],
                     "fixed_only_rate": fixed_rates[-1] - free_rates[-1], "n": args.n,
                     "fixed_failures": json.dumps(fixed_fail),
                     "free_failures_after_fixed_success": json.dumps(
                         {k: v for k, v in counts[-1].items() if k != "SUCCESS"})})
    out_dir = Path(args.out)
    write_csv(out_dir / "fig2.csv", rows)
    write_csv(out_dir / "fig2_paths.csv", path_rows(big_x0, big_tf, out))

    plt = figure()
    fig, ax = plt.subplots(figsize=(6, 3.5))
    pos = np.arange(len(guesses))
    free_pct = 100 * np.array(free_rates)
    fixonly_pct = 100 * np.array(fixed_rates) - free_pct
    ax.bar(pos, free_pct, 0.6, color="tab:blue", label="free")
    ax.bar(pos, fixonly_pct, 0.6, bottom=free_pct, color="lightsteelblue", label="fix/free")
    ax.set_xticks(pos, [f"{g:g}" for g in guesses])
    ax.set_xlabel(r"initial guess of $t_f$ ($\tilde t_f^*$)")
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(0, 100)
    ax.set_title(f"Alg. 2, warm start with the fixed-time solution (n = {args.n})")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out_dir / "fig2.png", dpi=120)

    print(f"Fig. 2: Alg. 2 success rates, n = {args.n}, seed {args.seed}, {args.nodes} nodes, "
          f"tol {args.tol}, {args.condition}, {args.guess} guess; {wall:.1f} s incl. compile")
    print("t_f guess | fixed  | free   | free failures after a fixed success")
    for guess, fr, fe, c in zip(guesses, fixed_rates, free_rates, counts):
        fails = ", ".join(f"{k} {v}" for k, v in c.items() if k != "SUCCESS")
        print(f"{guess:9g} | {fmt_rate(fr)} | {fmt_rate(fe)} | {fails}")
    print("(the paper gives Fig. 2 as an image only: no numbers to compare)")
    return dict(experiment="fig2", **common(args), guess=args.guess, tf_guesses=guesses,
                fixed_success_rate=fixed_rates, free_success_rate=free_rates,
                free_failures_after_fixed_success=counts, wall_s=wall, chunk_s=times)


# ---- figure 3 ----------------------------------------------------------------------------------


def fig3(args) -> dict:
    ks = parse_ints(args.ks)
    x0 = np.asarray(sample_initial_states(jax.random.key(args.seed), args.n))
    tf = np.full(args.n, args.tf, float)
    solver, model = CollocationSolver(tol=args.tol), Quadrotor()
    rows, path_out, results = [], [], []
    for k in ks:
        def fn(x, t, active, k=k):
            march, free = algorithm_3(solver, model, x, t, k, args.nodes, args.schedule,
                                      args.condition, args.march_start, active=active)
            f = dict(reached=march.reached, failed_step=march.failed_step,
                     failed_status=march.failed_status, march_jacobians=march.jacobians,
                     march_iterations=march.iterations)
            f.update({"free_" + key: v for key, v in sol_fields(free).items()})
            return f

        n_chunks, size = chunks(args.n, args.batch)
        # The first call compiles (and runs one chunk); the timed run follows on the same shapes.
        t0 = time.perf_counter()
        run_chunked(fn, x0[:size], tf[:size], args.batch)
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        out, times = run_chunked(fn, x0, tf, args.batch)
        wall = time.perf_counter() - t0
        reached = out["reached"]
        ok = out["free_status"] == Status.SUCCESS
        march_fail = status_counts(out["failed_status"][~reached])
        free_fail = status_counts(out["free_status"][reached & ~ok])
        jacobians = out["march_jacobians"] + out["free_jacobians"]
        r = dict(K=k, success_rate=float(ok.mean()), march_reached_rate=float(reached.mean()),
                 s_per_path=wall / args.n, first_call_s=first, n=args.n,
                 mean_jacobians_per_path=float(jacobians.mean()),
                 median_failed_step=median(out["failed_step"][~reached]),
                 march_failures=march_fail, free_failures_after_march=free_fail)
        results.append(r)
        rows.append({key: json.dumps(v) if isinstance(v, dict) else v for key, v in r.items()})
        for row in path_rows(x0, tf, out):
            path_out.append({"K": k, **row})
        print(f"  K = {k}: done in {first:.1f} s (first call) + {wall:.1f} s (timed)", flush=True)
    out_dir = Path(args.out)
    name = "fig3" if args.schedule == "uniform" else f"fig3_{args.schedule}"
    write_csv(out_dir / f"{name}.csv", rows)
    write_csv(out_dir / f"{name}_paths.csv", path_out)

    plt = figure()
    fig, ax = plt.subplots(figsize=(6, 3.5))
    pos = np.arange(len(ks))
    free_pct = 100 * np.array([r["success_rate"] for r in results])
    fix_pct = 100 * np.array([r["march_reached_rate"] for r in results]) - free_pct
    ax.bar(pos, free_pct, 0.6, color="tab:blue", label="free")
    ax.bar(pos, fix_pct, 0.6, bottom=free_pct, color="lightsteelblue", label="fix/free")
    ax.set_xticks(pos, [str(k) for k in ks])
    ax.set_xlabel("marching steps K")
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(0, 100)
    ax2 = ax.twinx()
    ax2.plot(pos, [r["s_per_path"] for r in results], "k-.", marker="o", label="time per path")
    ax2.set_ylabel("time per path (s)")
    ax2.set_ylim(bottom=0)
    ax.set_title(f"Alg. 3, {args.schedule} space marching, $t_f$ guess {args.tf:g} (n = {args.n})")
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, fontsize=8, loc="upper left")
    fig.tight_layout()
    fig.savefig(out_dir / f"{name}.png", dpi=120)

    start = "" if args.schedule == "uniform" else f" from {args.march_start:g}"
    print(f"Fig. 3: Alg. 3 ({args.schedule} steps{start}), t_f guess {args.tf:g}, n = {args.n}, "
          f"seed {args.seed}, {args.nodes} nodes, tol {args.tol}, "
          f"{args.condition}, batch {min(args.batch, args.n)}, {jax.devices()[0].platform}")
    print("   K | success | march reached | s/path | first call s | march failures | free failures")
    for r in results:
        mf = ", ".join(f"{k} {v}" for k, v in r["march_failures"].items())
        ff = ", ".join(f"{k} {v}" for k, v in r["free_failures_after_march"].items())
        print(f"{r['K']:4d} | {fmt_rate(r['success_rate'])}  | "
              f"{fmt_rate(r['march_reached_rate'])}        "
              f"| {r['s_per_path']:6.3f} | {r['first_call_s']:12.1f} | {mf or '-'} | {ff or '-'}")
    print("(the paper gives Fig. 3 as an image only; its text: 99% and about 17 s per path "
          "with the NN t_f predictor and K = 60)")
    return dict(experiment="fig3", **common(args), schedule=args.schedule,
                march_start=args.march_start if args.schedule == "geometric" else None,
                tf_guess=args.tf, ks=ks, results=results)


def fig5(args) -> dict:
    """Alg. 3 with the t_f guess from a constant, the linear fit or the MLP, vs K (Fig. 5)."""
    from landing_jax.tf_predictor import ConstantTfPredictor, default_predictor, reference_linear_predictor

    ks = parse_ints(args.ks)
    x0 = np.asarray(sample_initial_states(jax.random.key(args.seed), args.n))
    predictors = {"constant": ConstantTfPredictor(args.tf), "linear": reference_linear_predictor(),
                  "mlp": default_predictor()}
    names = args.tf_predictors.split(",")
    guesses = {name: np.asarray(predictors[name](jnp.asarray(x0)), float) for name in names}
    solver, model = CollocationSolver(tol=args.tol), Quadrotor()
    results, path_out = [], []
    for k in ks:
        def fn(x, t, active, k=k):
            march, free = algorithm_3(solver, model, x, t, k, args.nodes, "uniform",
                                      args.condition, active=active)
            f = dict(reached=march.reached, failed_status=march.failed_status)
            f.update({"free_" + key: v for key, v in sol_fields(free).items()})
            return f

        _, size = chunks(args.n, args.batch)
        run_chunked(fn, x0[:size], guesses[names[0]][:size], args.batch)  # compiles
        for name in names:  # t_f is data: one compiled program per K for every predictor
            t0 = time.perf_counter()
            out, _ = run_chunked(fn, x0, guesses[name], args.batch)
            wall = time.perf_counter() - t0
            ok = out["free_status"] == Status.SUCCESS
            results.append(dict(predictor=name, K=k, success_rate=float(ok.mean()),
                                march_reached_rate=float(out["reached"].mean()),
                                s_per_path=wall / args.n, n=args.n))
            for row in path_rows(x0, guesses[name], out):
                path_out.append({"predictor": name, "K": k, **row})
            print(f"  K = {k}, {name}: {ok.mean():.0%} in {wall:.1f} s", flush=True)
    out_dir = Path(args.out)
    write_csv(out_dir / "fig5.csv", results)
    write_csv(out_dir / "fig5_paths.csv", path_out)

    plt = figure()
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(9, 3.5))
    for name in names:
        rs = [r for r in results if r["predictor"] == name]
        ax.plot(ks, [100 * r["success_rate"] for r in rs], marker="o", label=name)
        ax2.plot(ks, [r["s_per_path"] for r in rs], marker="o", label=name)
    ax.set_xlabel("marching steps K")
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(0, 100)
    ax2.set_xlabel("marching steps K")
    ax2.set_ylabel("time per path (s)")
    ax2.set_ylim(bottom=0)
    ax.legend(fontsize=8)
    fig.suptitle(f"Alg. 3 (uniform steps) with predicted $t_f$ guesses (n = {args.n})")
    fig.tight_layout()
    fig.savefig(out_dir / "fig5.png", dpi=120)
    print("predictor |  K | success | march reached | s/path")
    for r in results:
        print(f"{r['predictor']:>9} | {r['K']:2d} | {fmt_rate(r['success_rate'])}  | "
              f"{fmt_rate(r['march_reached_rate'])}        | {r['s_per_path']:.3f}")
    return dict(experiment="fig5", **common(args), ks=ks, results=results)


def _finite(obj):
    """Replace NaN/inf floats by None, so that the printed JSON is strict."""
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


# ---- command line ------------------------------------------------------------------------------


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)

    def add_common(p):
        p.add_argument("--n", type=int, default=100, help="uniform samples of S0 (default 100)")
        p.add_argument("--seed", type=int, default=0)
        p.add_argument("--out", default="results/paper", help="results folder")
        p.add_argument("--nodes", type=int, default=81, help="mesh nodes (default 81)")
        p.add_argument("--tol", type=float, default=1e-3,
                       help="collocation tolerance (default 1e-3)")
        p.add_argument("--batch", type=int, default=256, help="most paths per compiled batch")
        p.add_argument("--condition", default="scaled_hamiltonian",
                       choices=["scaled_hamiltonian", "hamiltonian"],
                       help="free-time condition: t_f H(1) = 0 (default) or H(1) = 0")

    for name, helptext in (("table1", "Alg. 1 success vs t_f guess (Table 1)"),
                           ("fig2", "Alg. 2 fixed/free success vs t_f guess (Fig. 2)")):
        p = sub.add_parser(name, help=helptext)
        add_common(p)
        p.add_argument("--tf-guesses", default=None, help="comma-separated t_f guesses")
        p.add_argument("--guess", default="straight", choices=["straight", "zero"],
                       help="trivial initial path: x linear x0 -> 0 with zero costate "
                            "(default), or the paper's all-zero path")
    p = sub.add_parser("fig3", help="Alg. 3 success and time per path vs K (Fig. 3)")
    add_common(p)
    p.add_argument("--ks", default="10,20,40,60", help="comma-separated marching steps K")
    p.add_argument("--tf", type=float, default=24.0, help="t_f guess (default 24, as in the paper)")
    p.add_argument("--schedule", default="uniform", choices=["uniform", "geometric"])
    p.add_argument("--march-start", type=float, default=1e-3,
                   help="first s of the geometric schedule (default 1e-3)")
    p = sub.add_parser("fig5", help="Alg. 3 with constant / linear / MLP t_f guesses vs K (Fig. 5)")
    add_common(p)
    p.add_argument("--ks", default="10,20,40,60", help="comma-separated marching steps K")
    p.add_argument("--tf", type=float, default=24.0, help="the constant predictor's t_f")
    p.add_argument("--tf-predictors", default="constant,linear,mlp")
    args = parser.parse_args(argv)

    result = {"table1": table1, "fig2": fig2, "fig3": fig3, "fig5": fig5}[args.command](args)
    print(json.dumps(_finite(result)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
