"""A learned warm start for the solver: the closed loop's path and a costate network's lambda
(docs/control.md, "A learned warm start"; issue 25's item 6).

    python experiments/control/learned_warm_start.py --work WORK --out OUT

1. Data: `--n-paths` optimal landings of seed `--seed` (52700: a training-side seed, never a
   benchmark's), the dataset format, resumable (WORK/data).
2. A costate network lambda(x) (`LearnedFeedback(output="costate")`, 128 x 3 tanh) fitted to
   their (state, costate) pairs, every costate weighted alike (WORK/costate.eqx).
3. On the pipeline benchmark's states (`bench_pipeline.py`: seed 7, `--batch` 256), the guess
   of each state: the shipped controller's closed loop x(t) up to its landing time t_land
   (`closed_loop_guess`), the network's lambda(x(t)) along it, t_f = t_land, on the problem's
   mesh; then the fast path's strict free-time solve from it (`LandingPipeline.from_guess`),
   its (2N - 1)-node refinement and strict checks (`refine`, `assess`) and `conclude`: no
   library, no march.
4. Side by side in one run: `landing_jax.solve` as shipped (its fast path from the library, the
   cheapest-extremal check) on the same states. Reports per way: strictly solved, seconds per
   path after compiling (the guess's flights timed apart), Newton iterations, and the learned
   way's cost against the shipped one (rows above it by more than 1e-6, relative); and the
   learned way with the rows it fails solved by `landing_jax.solve` (`with_fallback`).

Writes OUT/learned_warm_start.json and prints it.
"""

import argparse
import dataclasses
import json
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import landing_jax  # noqa: E402
from landing_jax import Status  # noqa: E402
from landing_jax.control import (  # noqa: E402
    ClosedLoopSimulator,
    closed_loop_guess,
    default_controller,
    fit_feedback,
    load_controller,
    make_feedback_network,
    pairs_of,
    save_controller,
    training_targets,
    with_terminal_regulator,
)
from landing_jax.data import generate_dataset  # noqa: E402
from landing_jax.models import Quadrotor, sample_initial_states  # noqa: E402
from landing_jax.pipeline import (  # noqa: E402
    LandingPipeline,  # noqa: E402
    default_execution,
    default_problem,
    default_warm_start,
)


def costate_network(work: Path, args):
    path = work / f"costate_{args.n_paths}_{args.epochs}.eqx"
    if path.exists():
        return load_controller(path), None
    data = generate_dataset(work / f"data_{args.n_paths}", args.n_paths, seed=args.seed, chunk_size=256, progress=False)
    pairs = pairs_of([data])
    targets = np.asarray(training_targets(pairs, "costate"))
    start = time.perf_counter()
    net = make_feedback_network(pairs["x"], targets, key=jax.random.key(args.seed + 1), output="costate",
                                width=128, depth=3)
    net, history = fit_feedback(net, pairs["x"], targets, key=jax.random.key(args.seed + 2), epochs=args.epochs,
                                batch_size=512, learning_rate=2e-3)
    seconds = time.perf_counter() - start
    save_controller(path, net)
    return net, {"pairs": int(targets.shape[0]), "epochs": args.epochs, "fit_s": seconds,
                 "final_loss": float(np.asarray(history.train)[-1])}


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work", default="results/learned_warm_start_work")
    parser.add_argument("--out", default="results/learned_warm_start")
    parser.add_argument("--n-paths", type=int, default=1024)
    parser.add_argument("--seed", type=int, default=52700)
    parser.add_argument("--epochs", type=int, default=100)
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--refine-fraction", type=float, default=None,
                        help="WarmStart.refine_fraction of the solve from the guess (default: shipped)")
    parser.add_argument("--mesh-refinements", type=int, default=None,
                        help="WarmStart.mesh_refinements of the solve from the guess (default: shipped)")
    parser.add_argument("--max-iterations", type=int, default=None,
                        help="Newton iterations per mesh round of the solve from the guess (default: shipped, 20)")
    parser.add_argument("--max-jacobians", type=int, default=None,
                        help="Jacobian evaluations per mesh round of the solve from the guess (default: shipped, 8)")
    parser.add_argument("--uniform-mesh", action="store_true",
                        help="the solve from the guess on its uniform nodes (WarmStart.adapt_mesh off, as the "
                             "shipped fast path since e145f9b); default: its mesh adapted to the guess first, as in "
                             "docs/control.md's runs")
    parser.add_argument("--resolution", type=float, default=0.05, help="the guess flights' save interval [s]")
    parser.add_argument("--rtol", type=float, default=1e-7, help="the guess flights' relative tolerance")
    args = parser.parse_args()
    work, out = Path(args.work), Path(args.out)
    work.mkdir(parents=True, exist_ok=True)
    out.mkdir(parents=True, exist_ok=True)
    report = {"execution": repr(default_execution()), "args": vars(args)}

    net, fit = costate_network(work, args)
    report["costate_network"] = fit or "loaded"

    x0 = np.asarray(sample_initial_states(jax.random.key(7), args.batch))
    problem, warm = default_problem(), default_warm_start()
    execution = default_execution()
    guess_warm = dataclasses.replace(
        warm, refine_fraction=warm.refine_fraction if args.refine_fraction is None else args.refine_fraction,
        mesh_refinements=warm.mesh_refinements if args.mesh_refinements is None else args.mesh_refinements,
        adapt_mesh=not args.uniform_mesh)
    pipeline = LandingPipeline(problem, guess_warm, execution.linear_solver, execution.compaction)

    # the shipped solve, twice (the first compiles or loads its programs)
    landing_jax.solve(x0)
    start = time.perf_counter()
    shipped = landing_jax.solve(x0)
    shipped_s = (time.perf_counter() - start) / args.batch

    # the guess: the shipped controller's flights
    controller = default_controller()
    flight = dict(n_times=problem.n_nodes, resolution=args.resolution, rtol=args.rtol, atol=args.rtol * 1e-2)
    closed_loop_guess(controller, x0, **flight)  # compile
    start = time.perf_counter()
    guess = closed_loop_guess(controller, x0, **flight)
    flight_s = (time.perf_counter() - start) / args.batch
    lam = np.asarray(jax.vmap(jax.vmap(net.costate))(jnp.asarray(np.nan_to_num(guess["x"]))))
    y = np.concatenate([guess["x"], np.where(np.isfinite(guess["x"]), lam, np.nan)], axis=-1)

    solver = pipeline.warm_final_solver
    budget = {k: v for k, v in (("max_iterations", args.max_iterations), ("max_jacobians", args.max_jacobians))
              if v is not None}
    if budget:
        solver = eqx.tree_at(lambda s: s.newton, solver, dataclasses.replace(solver.newton, **budget))
    report["newton"] = repr(solver.newton)

    @eqx.filter_jit
    def from_guess(pipe, x0, y, tf):
        c = pipe.from_guess(x0, y, tf, solver)
        return pipe.conclude(x0, pipe.assess(pipe.refine(c)))

    args_ = (pipeline, jnp.asarray(x0), jnp.asarray(y), jnp.asarray(guess["tf"]))
    start = time.perf_counter()
    jax.block_until_ready(from_guess(*args_).cost)
    compile_s = time.perf_counter() - start
    start = time.perf_counter()
    learned = from_guess(*args_)
    jax.block_until_ready(learned.cost)
    learned_s = (time.perf_counter() - start) / args.batch

    ok_s, ok_l = np.asarray(shipped.success), np.asarray(learned.success)
    # the rows the learned guess fails, through the shipped solve (its programs are loaded)
    failed = np.flatnonzero(~ok_l)
    start = time.perf_counter()
    fallback = landing_jax.solve(x0[failed]) if failed.size else None
    fallback_s = (time.perf_counter() - start) / args.batch
    combined_cost = np.asarray(learned.cost).copy()
    combined_ok = ok_l.copy()
    if failed.size:
        combined_cost[failed] = np.asarray(fallback.cost)
        combined_ok[failed] = np.asarray(fallback.success)
    excess_c = (combined_cost - np.asarray(shipped.cost)) / np.asarray(shipped.cost)
    both_c = combined_ok & ok_s
    both = ok_s & ok_l
    excess = (np.asarray(learned.cost) - np.asarray(shipped.cost)) / np.asarray(shipped.cost)
    report.update(
        batch=args.batch, states="bench_pipeline's: uniform S0, seed 7",
        shipped={"solved": int(ok_s.sum()), "s_per_path": shipped_s,
                 "fast_path_rate": float(np.mean(np.asarray(shipped.fast_path)))},
        learned={"guess_landed": int(np.asarray(guess["landed"]).sum()), "solved": int(ok_l.sum()),
                 "flight_s_per_path": flight_s, "solve_s_per_path": learned_s,
                 "total_s_per_path": flight_s + learned_s, "compile_s": compile_s,
                 "mean_iterations": float(np.mean(np.asarray(learned.iterations)[ok_l])) if ok_l.any() else None,
                 "status_counts": {Status(int(k)).name: int(v) for k, v in
                                   zip(*np.unique(np.asarray(learned.status), return_counts=True))}},
        against_shipped={"both_solved": int(both.sum()),
                         "costlier_1e-6": int((excess[both] > 1e-6).sum()),
                         "cheaper_1e-6": int((excess[both] < -1e-6).sum()),
                         "max_excess": float(excess[both].max()) if both.any() else None,
                         "min_excess": float(excess[both].min()) if both.any() else None},
        with_fallback={"solved": int(combined_ok.sum()), "fallback_rows": int(failed.size),
                       "fallback_s_per_path": fallback_s,
                       "total_s_per_path": flight_s + learned_s + fallback_s,
                       "costlier_1e-6": int((excess_c[both_c] > 1e-6).sum()),
                       "cheaper_1e-6": int((excess_c[both_c] < -1e-6).sum())},
    )
    # the costate network as a feedback itself (u from the Hamiltonian's minimiser), for the record
    blended = with_terminal_regulator(net, (0.05, 0.2))
    flights = ClosedLoopSimulator(Quadrotor())(blended, x0)
    report["costate_feedback_landed"] = int(np.asarray(flights.landed).sum())
    (out / "learned_warm_start.json").write_text(json.dumps(report, indent=1))
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
