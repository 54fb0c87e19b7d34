"""Benchmark: the adaptive march with and without moving its last running paths into smaller
batches (`landing_jax._compaction`), on the same candidate rows, in one run.

    python experiments/march_compaction.py --states 32

Rows are four of the pipeline's candidate homotopies per state, for `--states` uniform samples
of S0: marching t_f = 24 and the t_f network's value, each also yaw-wrapped (the shipped
pipeline's two candidates in turned Earth axes came later and are not included). Each
variant is compiled, then timed on a second run. Writes results/march_compaction/
{trials.csv (how many paths were still running at each trial), summary.json}; the last
printed line is one JSON object with the run and compile times of both variants, whether they
gave the same paths, and the time of the free-time solve that follows the march.
"""

import argparse
import json
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from landing_jax.bvp import CollocationSolver  # noqa: E402
from landing_jax.continuation import AdaptiveMarch, adaptive_march  # noqa: E402
from landing_jax.models.quadrotor import sample_initial_states  # noqa: E402
from landing_jax.ocp import LandingArgs, PontryaginBVP  # noqa: E402
from landing_jax.pipeline import default_pipeline  # noqa: E402


def candidate_rows(pipe, x0):
    """Return (march x0 (4B, 12), marching t_f (4B,)): the pipeline's straight and yaw-wrapped
    candidates (a copy of that part of `LandingPipeline.__call__`)."""
    tf_pred = jnp.clip(pipe.tf_predictor(x0), 1.0, 60.0)
    tf = jnp.concatenate([jnp.full(x0.shape[0], 24.0), tf_pred] * 2)
    wrap = jnp.where(x0[:, 8] >= 0, -2 * jnp.pi, 2 * jnp.pi)
    shift = jnp.concatenate([jnp.zeros(2 * x0.shape[0]), wrap, wrap])
    return jnp.tile(x0, (4, 1)).at[:, 8].add(shift), tf


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--states", type=int, default=32)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--out", default="results/march_compaction")
    args = parser.parse_args(argv)

    pipe = default_pipeline()
    x0, tf = candidate_rows(pipe, sample_initial_states(jax.random.key(args.seed), args.states))
    bvp = PontryaginBVP(pipe.model, free_time=False)
    variants = {"plain": ((), ()), "compacted": (AdaptiveMarch().compaction, CollocationSolver().compaction)}
    results, summary, rows = {}, {"rows": int(x0.shape[0])}, []
    for name, (march_fractions, newton_fractions) in variants.items():
        solver = CollocationSolver(tol=pipe.march_tol, max_iterations=pipe.march_max_iterations,
                                   max_jacobians=pipe.march_max_jacobians, compaction=newton_fractions)
        control = AdaptiveMarch(start=pipe.march_start, max_trials=2 * pipe.n_steps, compaction=march_fractions)

        @jax.jit
        def march(x0, tf, solver=solver, control=control):
            return adaptive_march(solver, bvp, x0, tf, pipe.n_nodes, control)

        t0 = time.perf_counter()
        jax.block_until_ready(march(x0, tf))
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        result = jax.block_until_ready(march(x0, tf))
        run_s = time.perf_counter() - t0
        results[name] = result
        summary[name] = dict(run_s=run_s, compile_s=first - run_s, mean_trials=float(np.mean(result.steps)),
                             max_trials=int(np.max(result.steps)), reached=float(np.mean(result.reached)))
        print(name, summary[name], flush=True)
    # The free-time solve that follows the march in the pipeline, timed the same way: the
    # march is most of a solve.
    free = PontryaginBVP(pipe.model, free_time=True, free_time_condition="scaled_hamiltonian")
    final_solver = CollocationSolver(tol=pipe.tol, bc_tol=pipe.bc_tol)

    @jax.jit
    def final(march, x0, tf):
        guess = march.solution
        return final_solver.solve(free, guess.tau, guess.y, tf[:, None], LandingArgs(x0, tf), active=march.reached)

    jax.block_until_ready(final(results["compacted"], x0, tf))
    t0 = time.perf_counter()
    free_sol = jax.block_until_ready(final(results["compacted"], x0, tf))
    summary["free_time_solve_s"] = time.perf_counter() - t0
    summary["free_time_success"] = float(np.mean(free_sol.success))
    print("free-time solve", summary["free_time_solve_s"], flush=True)
    steps = np.asarray(results["plain"].steps)
    for trial in range(1, int(steps.max()) + 1):
        rows.append(dict(trial=trial, running=int(np.sum(steps >= trial))))
    a, b = results["plain"], results["compacted"]
    ok = np.asarray(a.reached)
    summary["same_paths"] = bool(np.array_equal(np.asarray(a.steps), np.asarray(b.steps))
                                 and np.array_equal(np.asarray(a.reached), np.asarray(b.reached))
                                 and np.array_equal(np.asarray(a.iterations), np.asarray(b.iterations)))
    summary["max_abs_dy"] = float(np.max(np.abs(np.asarray(a.solution.y)[ok] - np.asarray(b.solution.y)[ok])))
    summary["speedup"] = summary["plain"]["run_s"] / summary["compacted"]["run_s"]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "trials.csv", "w") as fh:
        fh.write("trial,running\n" + "".join(f"{r['trial']},{r['running']}\n" for r in rows))
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    print(json.dumps(summary))


if __name__ == "__main__":
    sys.exit(main())
