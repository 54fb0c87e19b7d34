"""The paper's section 4 / Fig. 6: nonlinear MPC tracking an optimal landing vs the optimal path.

    python experiments/mpc_vs_optimal.py            # defaults: --n 8 --extra-time 5

For a batch of `--n` reference paths of tests/data/reference_solutions.npz (SciPy solutions made
by experiments/make_test_data.py; the path whose t_f is closest to the paper's example, t_f* =
14.58 s, first, then the lowest other indices), the MPC of `landing_jax.control` (horizon 1.8 s
= 18 x 0.1 s, Gauss-Newton per horizon, warm-started) tracks the optimal (x*(t), u*(t)) in
closed loop until it lands (|g(x)| <= 1e-2 at a sampling time) or until t_f + extra_time; its
total cost (the paper's eq. 2 along the closed loop, from 0 to its landing time) is compared
with the optimal cost. Unless `--no-state-only` is given, a second MPC that tracks the states
only (control regularised to hover instead of following u*) is run on the same paths. Writes
results/mpc/mpc_vs_optimal.csv and results/mpc/fig6_example.png (3D path, position, attitude and
controls of the example, MPC vs optimal); its last printed line is one JSON object (means over
the batch).
"""

import argparse
import csv
import json
import time
from pathlib import Path

import equinox as eqx
import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from landing_jax.control import MPC, default_weights, reference_from_costates  # noqa: E402
from landing_jax.models import Quadrotor  # noqa: E402
from landing_jax.models.quadrotor import STATE_NAMES  # noqa: E402

REFERENCE = Path(__file__).resolve().parents[1] / "tests" / "data" / "reference_solutions.npz"
PAPER_TF = 14.58  # the paper's example: t_f* = 14.58 s, optimal cost 18.63, MPC cost 32.31


def pick_paths(tf: np.ndarray, n: int, example: int | None) -> np.ndarray:
    """Return n reference indices: the example (closest t_f to the paper's) first, then 0, 1, ..."""
    if example is None:
        example = int(np.argmin(np.abs(tf - PAPER_TF)))
    others = [i for i in range(len(tf)) if i != example]
    return np.array([example] + others[: n - 1])


def run_batch(mpc: MPC, x0, refs, n_steps: int, end_time):
    """Return the batched `ClosedLoop` (leading axis B) of `mpc` from x0 (B, 12)."""

    @eqx.filter_jit
    def batch(mpc, x0, refs, end_time):
        return jax.vmap(lambda x, r, te: mpc.closed_loop(x, r, n_steps, te))(x0, refs, end_time)

    out = batch(mpc, x0, refs, end_time)
    return jax.block_until_ready(out)


def plot_example(path: Path, ref, loops: dict, title: str):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t_opt = np.linspace(0.0, float(ref.final_time), 400)
    x_opt, u_opt = (np.asarray(a) for a in jax.vmap(ref)(jnp.asarray(t_opt)))
    mosaic = [["3d", "3d", "x", "y", "z"], ["3d", "3d", "phi", "theta", "psi"],
              ["T", "tau_x", "tau_y", "tau_z", "."]]
    fig = plt.figure(figsize=(17, 9.5))
    axes = fig.subplot_mosaic(mosaic, per_subplot_kw={"3d": {"projection": "3d"}})
    styles = {"optimal": dict(color="tab:red", lw=2.0)}
    colors = iter(["tab:blue", "tab:green"])
    ax3 = axes["3d"]
    ax3.plot(*x_opt[:, :3].T, label="optimal", **styles["optimal"])
    for name, loop in loops.items():
        styles[name] = dict(color=next(colors), lw=1.3, ls="--")
        ax3.plot(*np.asarray(loop.states)[:, :3].T, label=name, **styles[name])
    ax3.scatter(*x_opt[0, :3], color="k", s=20)
    ax3.set_xlabel("x"), ax3.set_ylabel("y"), ax3.set_zlabel("z")
    ax3.legend(loc="upper left")
    ax3.set_title(title, fontsize=10)
    for j, name in [(0, "x"), (1, "y"), (2, "z"), (6, "phi"), (7, "theta"), (8, "psi")]:
        ax = axes[name]
        ax.plot(t_opt, x_opt[:, j], **styles["optimal"])
        for key, loop in loops.items():
            ax.plot(np.asarray(loop.times), np.asarray(loop.states)[:, j], **styles[key])
        ax.set_title(STATE_NAMES[j])
    for j, name in enumerate(["T", "tau_x", "tau_y", "tau_z"]):
        ax = axes[name]
        ax.plot(t_opt, u_opt[:, j], **styles["optimal"])
        for key, loop in loops.items():
            times, u = np.asarray(loop.times), np.asarray(loop.controls)[:, j]
            live = np.diff(times) > 0  # steps after landing have zero length
            ax.step(times[:-1][live], u[live], where="post", **styles[key])
        ax.set_title(name)
        ax.set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--n", type=int, default=8, help="number of reference paths")
    parser.add_argument("--example", type=int, default=None,
                        help="reference index of the example (default: t_f closest to 14.58)")
    parser.add_argument("--extra-time", type=float, default=5.0,
                        help="stop the closed loop at t_f + this (s) if it has not landed")
    parser.add_argument("--no-state-only", action="store_true",
                        help="skip the state-tracking-only MPC variant")
    parser.add_argument("--out", default="results/mpc")
    args = parser.parse_args(argv)

    with np.load(REFERENCE) as data:
        ref_data = {k: data[k] for k in ("x0", "tf", "cost", "tau", "x", "lam")}
    idx = pick_paths(ref_data["tf"], args.n, args.example)
    model = Quadrotor()
    times = ref_data["tf"][idx, None] * ref_data["tau"][None]
    refs = jax.vmap(lambda t, x, lam: reference_from_costates(model, t, x, lam))(
        jnp.asarray(times), jnp.asarray(ref_data["x"][idx]), jnp.asarray(ref_data["lam"][idx])
    )
    x0 = jnp.asarray(ref_data["x0"][idx])
    end_time = jnp.asarray(ref_data["tf"][idx] + args.extra_time)
    mpc = MPC(model, default_weights())
    n_steps = int(np.ceil(float(end_time.max()) / mpc.dt - 1e-9))
    variants = {"MPC": mpc}
    if not args.no_state_only:
        variants["MPC (states only)"] = MPC(model, default_weights(), track_control=False)

    loops, seconds = {}, {}
    for name, controller in variants.items():
        start = time.perf_counter()
        loops[name] = run_batch(controller, x0, refs, n_steps, end_time)
        seconds[name] = time.perf_counter() - start
        print(f"{name}: {len(idx)} paths, {n_steps} steps, {seconds[name]:.1f} s (with compile)",
              flush=True)

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    opt_cost = ref_data["cost"][idx]
    rows = []
    for b, i in enumerate(idx):
        row = {"index": int(i), "tf": float(ref_data["tf"][i]), "optimal_cost": float(opt_cost[b])}
        for name, loop in loops.items():
            key = "mpc" if name == "MPC" else "mpc_state_only"
            x_ref = jax.vmap(jax.tree_util.tree_map(lambda a: a[b], refs))(loop.times[b])[0]
            row[f"{key}_cost"] = float(loop.cost[b])
            row[f"{key}_suboptimality"] = float(loop.cost[b] / opt_cost[b] - 1.0)
            row[f"{key}_landing_error"] = float(loop.landing_error[b])
            row[f"{key}_landing_time"] = float(loop.landing_time[b])
            row[f"{key}_landed"] = bool(loop.landed[b])
            row[f"{key}_max_position_deviation"] = float(
                jnp.max(jnp.linalg.norm(loop.states[b, :, :3] - x_ref[:, :3], axis=-1))
            )
        rows.append(row)
        print(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                       for k, v in row.items()))
    with open(out / "mpc_vs_optimal.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)

    ex = rows[0]
    example_loops = {k: jax.tree_util.tree_map(lambda a: a[0], v) for k, v in loops.items()}
    title = f"reference #{ex['index']}: t_f* = {ex['tf']:.2f} s, "
    title += f"optimal cost {ex['optimal_cost']:.2f}"
    title += "".join(f"\n{k}: cost {float(v.cost):.2f}, lands at {float(v.landing_time):.2f} s"
                     for k, v in example_loops.items())
    plot_example(out / "fig6_example.png", jax.tree_util.tree_map(lambda a: a[0], refs),
                 example_loops, title)

    def mean(key):
        return float(np.mean([r[key] for r in rows]))

    summary = {
        "n": len(rows),
        "optimal_cost": mean("optimal_cost"),
        "mpc_cost": mean("mpc_cost"),
        "mpc_landing_error": mean("mpc_landing_error"),
        "mean_suboptimality": mean("mpc_suboptimality"),
        "mpc_max_position_deviation": mean("mpc_max_position_deviation"),
        "mpc_landed_fraction": mean("mpc_landed"),
        "mpc_landing_delay": float(np.mean([r["mpc_landing_time"] - r["tf"] for r in rows])),
        "example": {k: ex[k] for k in ex if k in ("index", "tf", "optimal_cost", "mpc_cost",
                                                   "mpc_state_only_cost")},
        "horizon_s": mpc.horizon * mpc.dt,
        "dt": mpc.dt,
        "extra_time": args.extra_time,
        "seconds": seconds["MPC"],
    }
    if "MPC (states only)" in loops:
        summary["state_only"] = {
            "mpc_cost": mean("mpc_state_only_cost"),
            "mpc_landing_error": mean("mpc_state_only_landing_error"),
            "mean_suboptimality": mean("mpc_state_only_suboptimality"),
            "landed_fraction": mean("mpc_state_only_landed"),
            "landing_delay": float(np.mean([r["mpc_state_only_landing_time"] - r["tf"]
                                            for r in rows])),
        }
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
