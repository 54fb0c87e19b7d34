"""The paper's section 5 (Fig. 7): closed-loop feedback u = u*(x, grad V(x)) from value networks.

    python experiments/value_feedback.py        # the default run (about 5 min on 2 busy CPUs)

One value network per training-set size is fitted to the optimal cost-to-go of the first n paths
of a dataset (`landing_jax.data`), 20 states per path evenly spaced in time, as in the paper;
each size is trained twice: with the paper's value-only loss (mu = 0) and with the value +
costate loss mse(V) + mu mse(grad V, lambda) (`--mu`, default 1). The closed loops are
integrated from the first `--n-test` held-out initial states of the reference solutions
(tests/data/reference_solutions.npz: SciPy solutions made by experiments/make_test_data.py,
independent of the JAX solver) on [0, t_f*], t_f* their optimal final time, and compared with
the optimal paths: landing error |g(x(t_f*))| (distance to the terminal set), distance to the pad
|p(t_f*)|, lowest altitude (the model has no ground: a closed loop that misses the pad flies on
through the landing plane), and cost ratio = closed-loop cost on [0, t_f*] / optimal cost (only
meaningful together with the landing error: a path that does not land is not a cheaper
landing). Finally the closed loops
of the largest size from the first `--warm-start` test states, as (tau, x, grad V(x)) with t_f =
t_f*, are handed to the free-time collocation solver as initial guesses (the reference solutions
themselves, in the same batch, are the control group that must converge).

**Training-set sizes.** The paper trains on 1000, 1500 and 2000 paths (20,000-40,000 pairs).
Generating that many optimal paths takes over an hour of CPU, which this repository's default
run does not assume: by default it uses what exists, subsets of results/dataset_128 (128 paths,
121 of them successful; `--sizes 32,64,128` counts dataset rows, failed paths are skipped). For
the paper's setting, generate a large dataset and run

    python -m landing_jax dataset --out results/dataset_2000n --n-paths 2000 --seed 2000 \
        --chunk-size 64 --no-progress --yaw-wrap none --rotated-yaw none   # 72 min here
    python experiments/value_feedback.py --dataset results/dataset_2000n \
        --sizes 1000,1500,2000 --epochs 300 --out results/value_feedback_2000   # 12 min

Writes results/value_feedback/summary.csv (one row per size and loss), paths.csv (one row per
test path, size and loss), value_feedback.png (top: p(t) of one test path, optimal vs closed
loop, one panel per size, like Fig. 7; bottom: landing error and cost ratio vs size), and prints
as its last line one JSON object: per size the mean landing error and mean cost ratio of the
value + gradient networks (and the same for the value-only networks under "value_only"), n_test,
and the number of closed-loop initial guesses from which the BVP solver converged.
"""

import argparse
import csv
import json
import sys
import time
import warnings
from pathlib import Path

import equinox as eqx
import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import landing_jax  # noqa: E402
from landing_jax.bvp import CollocationSolver  # noqa: E402
from landing_jax.control import (  # noqa: E402
    ValueFeedback,
    costate_scale,
    make_value_network,
    train_value_network,
    value_network_losses,
)
from landing_jax.models import Quadrotor  # noqa: E402
from landing_jax.ocp import LandingArgs, PontryaginBVP  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = ROOT / "tests" / "data" / "reference_solutions.npz"


def subsample_pairs(pairs: dict, n_rows: int, states_per_path: int) -> dict:
    """Training pairs of the successful paths among the first n_rows dataset paths, with
    `states_per_path` states per path evenly spaced (in index, i.e. in time) among its M."""
    paths = pairs["path"]
    m = int(np.sum(paths == paths[0]))
    keep_paths = np.unique(paths[paths < n_rows])
    idx = np.unique(np.round(np.linspace(0, m - 1, states_per_path)).astype(int))
    rows = np.isin(paths, keep_paths).reshape(-1, m)[:, 0]
    out = {}
    for key in ("x", "value", "costate"):
        a = pairs[key].reshape((-1, m) + pairs[key].shape[1:])
        out[key] = a[rows][:, idx].reshape((-1,) + pairs[key].shape[1:])
    out["n_paths"] = int(keep_paths.size)
    return out


@eqx.filter_jit
def simulate(feedback: ValueFeedback, x0, tf):
    return jax.vmap(feedback.closed_loop)(x0, tf)


@eqx.filter_jit
def initial_guesses(feedback: ValueFeedback, loops):
    return jax.vmap(feedback.initial_guess)(loops)


def bvp_solve(tau, y, p, x0):
    """Free-time collocation solve of a batch of guesses; returns (success (B,), tf, cost)."""
    model = Quadrotor()
    bvp = PontryaginBVP(model, free_time=True)
    sol = eqx.filter_jit(CollocationSolver(tol=1e-3).solve)(
        bvp, tau, y, p, LandingArgs(x0, p[:, 0])
    )

    def cost(tau, y, tf):
        def running(z):
            return model.running_cost(z[:12], bvp.pmp.optimal_control(z[:12], z[12:]))

        return tf * jnp.trapezoid(jax.vmap(running)(y), tau)

    costs = jax.jit(jax.vmap(cost))(sol.tau, sol.y, sol.p[:, 0])
    success = np.asarray(sol.success) & (np.asarray(sol.p[:, 0]) > 0)
    return success, np.asarray(sol.p[:, 0]), np.asarray(costs), np.asarray(sol.status)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--dataset", default=str(ROOT / "results" / "dataset_128"))
    parser.add_argument("--reference", default=str(REFERENCE))
    parser.add_argument("--sizes", default="32,64,128",
                        help="training-set sizes: dataset paths (the paper: 1000,1500,2000)")
    parser.add_argument("--states-per-path", type=int, default=20)
    parser.add_argument("--n-test", type=int, default=16, help="held-out reference initial states")
    parser.add_argument("--mu", type=float, default=1.0, help="weight of the costate loss")
    parser.add_argument("--epochs", type=int, default=1000)
    parser.add_argument("--batch-size", type=int, default=128)
    parser.add_argument("--learning-rate", type=float, default=3e-3)
    parser.add_argument("--width", type=int, default=64)
    parser.add_argument("--depth", type=int, default=3)
    parser.add_argument("--warm-start", type=int, default=4,
                        help="test states whose closed loops are tried as BVP guesses (0: skip)")
    parser.add_argument("--plot-index", type=int, default=0, help="test path shown in the figure")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=str(ROOT / "results" / "value_feedback"))
    args = parser.parse_args(argv)

    sizes = [int(s) for s in args.sizes.split(",")]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    data = landing_jax.data.load_dataset(args.dataset)
    pairs = landing_jax.data.training_pairs(data)
    n_rows = data["success"].shape[0]
    if max(sizes) > n_rows:
        warnings.warn(f"{args.dataset} has {n_rows} paths; larger sizes use all of them")
    with np.load(args.reference) as f:
        ref = {k: f[k] for k in ("x0", "tf", "cost", "lam0", "tau", "x", "lam")}
    n_test = min(args.n_test, ref["x0"].shape[0])
    x0_test, tf_test, cost_test = (jnp.asarray(ref[k][:n_test]) for k in ("x0", "tf", "cost"))
    model = Quadrotor()
    variants = {"value_gradient": args.mu, "value_only": 0.0}

    rows, path_rows, loops, nets = [], [], {}, {}
    for size in sizes:
        train = subsample_pairs(pairs, size, args.states_per_path)
        scale = costate_scale(train["costate"])
        for name, mu in variants.items():
            t0 = time.perf_counter()
            net = make_value_network(train["x"], train["value"], key=jax.random.key(args.seed),
                                     width=args.width, depth=args.depth)
            net, history = train_value_network(
                net, train["x"], train["value"], train["costate"],
                key=jax.random.key(args.seed + 1), gradient_weight=mu, epochs=args.epochs,
                batch_size=args.batch_size, learning_rate=args.learning_rate,
            )
            train_s = time.perf_counter() - t0
            # held out: V(x0) = optimal cost and grad V(x0) = lambda(0) on all reference states
            v_held, g_held = value_network_losses(net, ref["x0"], ref["cost"], ref["lam0"], scale)
            v_rel = float(np.mean(np.abs(np.asarray(jax.vmap(net)(jnp.asarray(ref["x0"])))
                                         - ref["cost"]) / ref["cost"]))
            feedback = ValueFeedback(model, net)
            t0 = time.perf_counter()
            loop = jax.block_until_ready(simulate(feedback, x0_test, tf_test))
            sim_s = time.perf_counter() - t0
            loops[size, name], nets[size, name] = loop, feedback
            ok = np.asarray(loop.success)
            err, pad = np.asarray(loop.landing_error), np.asarray(loop.pad_distance)
            ratio = np.asarray(loop.cost) / np.asarray(cost_test)
            below = np.asarray(loop.min_altitude) < 0
            rows.append(dict(
                size=size, loss=name, mu=mu, n_paths=train["n_paths"], n_pairs=len(train["value"]),
                train_value_loss=float(history.value_loss[-1]),
                train_gradient_loss=float(history.gradient_loss[-1]),
                heldout_value_loss=float(v_held), heldout_value_rel_error=v_rel,
                heldout_gradient_loss=float(g_held),
                landing_error_mean=float(np.mean(err[ok])) if ok.any() else float("nan"),
                landing_error_median=float(np.median(err[ok])) if ok.any() else float("nan"),
                pad_distance_mean=float(np.mean(pad[ok])) if ok.any() else float("nan"),
                cost_ratio_mean=float(np.mean(ratio[ok])) if ok.any() else float("nan"),
                n_below_ground=int((below & ok).sum()), n_failed=int((~ok).sum()),
                train_s=round(train_s, 1), simulate_s=round(sim_s, 1),
            ))
            for i in range(n_test):
                path_rows.append(dict(size=size, loss=name, test_index=i, success=bool(ok[i]),
                                      landing_error=float(err[i]), pad_distance=float(pad[i]),
                                      min_altitude=float(loop.min_altitude[i]),
                                      cost=float(loop.cost[i]), optimal_cost=float(cost_test[i]),
                                      tf=float(tf_test[i])))
            r = rows[-1]
            print(f"size {size:5d} ({r['n_paths']} paths, {r['n_pairs']} pairs) {name:14s}"
                  f" train {train_s:5.1f}s  loss V {r['train_value_loss']:.2e} grad "
                  f"{r['train_gradient_loss']:.2e} | held-out V rel {v_rel:.3f} grad "
                  f"{r['heldout_gradient_loss']:.2f} | landing error "
                  f"{r['landing_error_median']:.1f} (median), cost ratio "
                  f"{r['cost_ratio_mean']:.2f},"
                  f" below ground {r['n_below_ground']}, failed {r['n_failed']}",
                  flush=True)

    for name, table in (("summary.csv", rows), ("paths.csv", path_rows)):
        with open(out / name, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(table[0]))
            writer.writeheader()
            writer.writerows(table)

    # ---- closed loops as initial guesses of the free-time BVP
    warm = {}
    k = min(args.warm_start, n_test)
    if k > 0:
        size = sizes[-1]
        taus, ys, ps = [], [], []
        for name in variants:
            sub = jax.tree_util.tree_map(lambda a: a[:k], loops[size, name])
            tau, y, p = initial_guesses(nets[size, name], sub)
            taus.append(tau), ys.append(y), ps.append(p)
        # control group: the reference solutions on the same uniform mesh
        n_nodes = taus[0].shape[1]
        grid = np.linspace(0.0, 1.0, n_nodes)
        yr = np.concatenate([ref["x"][:k], ref["lam"][:k]], axis=-1)
        yr = np.stack([np.stack([np.interp(grid, ref["tau"], path[:, j]) for j in range(24)], 1)
                       for path in yr])
        taus.append(jnp.tile(jnp.asarray(grid), (k, 1))), ys.append(jnp.asarray(yr))
        ps.append(jnp.asarray(ref["tf"][:k, None]))
        t0 = time.perf_counter()
        success, tf_bvp, cost_bvp, status = bvp_solve(
            jnp.concatenate(taus), jnp.concatenate(ys), jnp.concatenate(ps),
            jnp.tile(x0_test[:k], (len(taus), 1)))
        bvp_s = time.perf_counter() - t0
        labels = list(variants) + ["reference"]
        for j, label in enumerate(labels):
            s = slice(j * k, (j + 1) * k)
            same = success[s] & (np.abs(cost_bvp[s] - ref["cost"][:k]) < 1e-2 * ref["cost"][:k])
            warm[label] = dict(successes=int(success[s].sum()), same_cost=int(same.sum()),
                               status=status[s].tolist())
        print(f"BVP from closed-loop guesses (size {size}, {k} states, {bvp_s:.0f}s incl. "
              f"compile): {warm}", flush=True)

    plot(out / "value_feedback.png", sizes, variants, loops, ref, rows, args.plot_index, n_test)

    def summary(name):
        return {str(r["size"]): {"landing_error": r["landing_error_mean"],
                                 "cost_ratio": r["cost_ratio_mean"],
                                 "n_below_ground": r["n_below_ground"]}
                for r in rows if r["loss"] == name}

    result = {"sizes": summary("value_gradient"), "value_only": summary("value_only"),
              "mu": args.mu, "n_test": n_test,
              "n_failed_integrations": sum(r["n_failed"] for r in rows),
              "bvp_warm_start_successes": warm.get("value_gradient", {}).get("successes"),
              "bvp_warm_start_successes_value_only": warm.get("value_only", {}).get("successes"),
              "bvp_warm_start_tried": k,
              "bvp_reference_guess_successes": warm.get("reference", {}).get("successes")}
    print(json.dumps(result))


LABELS = {"value_gradient": "value + costate loss", "value_only": "value-only loss (paper)"}


def plot(path, sizes, variants, loops, ref, rows, index, n_test):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    index = min(index, n_test - 1)
    ncols = max(len(sizes), 3)
    fig = plt.figure(figsize=(4.2 * ncols, 7.5))
    grid = fig.add_gridspec(2, ncols)
    t_ref = ref["tau"] * ref["tf"][index]
    colours = ("C0", "C1", "C2")
    for c, size in enumerate(sizes):
        ax = fig.add_subplot(grid[0, c])
        for j, label in enumerate("xyz"):
            ax.plot(t_ref, ref["x"][index][:, j], color=colours[j])
            for name, style in zip(variants, ("--", ":")):
                loop = loops[size, name]
                ax.plot(np.asarray(loop.times[index]), np.asarray(loop.states[index][:, j]), style,
                        color=colours[j])
        ax.set_title(f"$NN_{{{size}}}$ (test path {index})")
        ax.set_xlabel("t [s]")
        lim = 1.5 * np.abs(ref["x"][index][:, :3]).max()
        ax.set_ylim(-lim, lim)
        if c == 0:
            ax.set_ylabel("position [m]")
            handles = [Line2D([], [], color=colour, label=f"${q}$") for colour, q in
                       zip(colours, "xyz")]
            handles += [Line2D([], [], color="k", ls=style, label=label) for style, label in
                        zip(("-", "--", ":"), ("optimal", *(LABELS[n] for n in variants)))]
            ax.legend(handles=handles, fontsize=6, ncol=2, loc="lower left")
    panels = (
        (("landing_error_median",), "landing error |g(x(t_f*))| (median)", True),
        (("cost_ratio_mean",), "closed-loop cost / optimal cost (mean)", False),
        (("heldout_gradient_loss", "train_gradient_loss"),
         "costate error, normalised mse\n(solid: held-out x0, dashed: training)", True),
    )
    for c, (keys, label, log) in enumerate(panels):
        ax = fig.add_subplot(grid[1, c])
        for (name, marker), colour in zip(zip(variants, ("o", "s")), ("C0", "C3")):
            rs = [r for r in rows if r["loss"] == name]
            for key, style in zip(keys, ("-", "--")):
                ax.plot([r["size"] for r in rs], [r[key] for r in rs], style, marker=marker,
                        color=colour, label=LABELS[name] if style == "-" else None)
        ax.set_xscale("log")
        ax.set_xticks(sizes, [str(size) for size in sizes])
        ax.minorticks_off()
        if log:
            ax.set_yscale("log")
        else:
            ax.axhline(1.0, color="k", lw=0.8)
        ax.set_xlabel("training paths")
        ax.set_ylabel(label)
        ax.legend(fontsize=8)
    fig.suptitle("Closed-loop feedback u*(x, grad V(x)) from value networks vs optimal landing")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
