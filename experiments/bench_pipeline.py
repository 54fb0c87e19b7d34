"""Benchmark: the whole landing_jax pipeline against the paper's Alg. 3 with scipy, in one run.

    python experiments/bench_pipeline.py --batch 256 --scipy-count 8

landing_jax solves `--batch` uniform samples of the initial set S0 (after one compile run on
the same shapes); scipy.integrate.solve_bvp runs the paper's Alg. 3 (K = 60 uniform steps,
t_f guess 24, the t_f * H form) on the first `--scipy-count` of the same states. Writes
results/bench_pipeline.json; the last printed line is one JSON object with s_per_path,
success_rate, scipy_s_per_path, scipy_success_rate, ratio, compile_s (the first call, which
compiles, or loads the programs from the cache), peak_rss_mb, execution (the
`Execution` it ran with: linear solver, rows per program, workers, devices), fast_path_rate
(share of states the warm starts from the library solved, without the homotopies from the
origin) and solves_per_path (an estimate from the kept candidate only:
candidates run times its homotopy steps plus its start and final solves; a row the fast path
failed also counts two solves per neighbour, the least a failed warm march takes, so the
fallback's share is a lower bound). `--library none` runs the pipeline without the fast path.
"""

import argparse
import dataclasses
import json
import resource
import sys
import time
from pathlib import Path

from landing_jax.experimental import host_devices_from_environment

# As the CLI does: LANDING_JAX_HOST_DEVICES=D host devices (default one).
host_devices_from_environment()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import landing_jax  # noqa: E402
from landing_jax.baselines.scipy_quadrotor import space_marching  # noqa: E402
from landing_jax.experimental import configured, parse_rotated_yaw, wait_for_background_compiles  # noqa: E402
from landing_jax.models.quadrotor import sample_initial_states  # noqa: E402
from landing_jax.pipeline import default_execution  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--scipy-count", type=int, default=8)
    parser.add_argument("--n-steps", type=int, default=30)
    parser.add_argument("--yaw-wrap", default=None, choices=["none", "predictor", "all"],
                        help="yaw-wrapped candidate copies (default: shipped, 'all')")
    parser.add_argument("--rotated-yaw", default=None,
                        help="initial yaws of the candidates in turned Earth axes, or 'none' "
                             "(default: shipped, pi/2,-pi/2)")
    parser.add_argument("--dtype", default="float64", choices=["float64", "float32"],
                        help="precision of the landing_jax solve (float32 for GPU throughput)")
    parser.add_argument("--library", default=None,
                        help="library of solved landings: a path, or 'none' (default: shipped)")
    parser.add_argument("--check-turn", default=None,
                        help="the cheapest-extremal check's yaw-turn threshold in rad, or 'none' (default: shipped)")
    parser.add_argument("--check-tf-margin", default=None,
                        help="its t_f margin over the t_f network in s, or 'none' (default: shipped)")
    parser.add_argument("--check-mirror", default=None,
                        help="the cheapest-extremal check's mirror turn (rad; 'none': no mirror rule)")
    parser.add_argument("--check-near", default=None,
                        help="the cheapest-extremal check's far-landing ratio ('none': no such rule)")
    parser.add_argument("--check-retry", default=None,
                        help="the trials of its second round's failed solves ('none': no second round)")
    parser.add_argument("--check-skip-known", default=None, choices=["on", "off"],
                        help="its screen of the marches that reach the row's own extremal (default: shipped)")
    parser.add_argument("--out", default="results/bench_pipeline.json")
    args = parser.parse_args(argv)

    x0 = np.asarray(sample_initial_states(jax.random.key(args.seed), args.batch)).astype(args.dtype)
    # The command line's options, made into `solve`'s problem and warm start as the CLI does.
    options = dict(n_steps=args.n_steps)
    if args.yaw_wrap is not None:
        options["yaw_wrap"] = args.yaw_wrap
    if args.library is not None:
        options["library"] = None if args.library == "none" else args.library
    if args.rotated_yaw is not None:
        options["rotated_yaw"] = parse_rotated_yaw(args.rotated_yaw)
    configured_ = configured(**options)
    problem, warm = configured_["problem"], configured_["warm_start"]
    check_args = (args.check_turn, args.check_tf_margin, args.check_mirror, args.check_near, args.check_retry,
                  args.check_skip_known)
    if any(v is not None for v in check_args):
        value = lambda text, shipped: shipped if text is None else (None if text == "none" else float(text))
        check = dataclasses.replace(warm.check, turn=value(args.check_turn, warm.check.turn),
                                    tf_margin=value(args.check_tf_margin, warm.check.tf_margin),
                                    mirror=value(args.check_mirror, warm.check.mirror),
                                    near=value(args.check_near, warm.check.near),
                                    retry=value(args.check_retry, warm.check.retry))
        check = dataclasses.replace(check, retry=None if check.retry is None else int(check.retry),
                                    skip_known=check.skip_known if args.check_skip_known is None
                                    else args.check_skip_known == "on")
        warm = dataclasses.replace(warm, check=check)
        options.update(check_turn=check.turn, check_tf_margin=check.tf_margin, check_mirror=check.mirror,
                       check_near=check.near, check_retry=check.retry, check_skip_known=check.skip_known)
    execution = default_execution()
    t0 = time.perf_counter()
    jax.block_until_ready(landing_jax.solve(x0, problem, warm).tf)
    compile_s = time.perf_counter() - t0
    wait_for_background_compiles()  # the stages this batch did not need, compiled meanwhile
    t0 = time.perf_counter()
    sol = landing_jax.solve(x0.copy(), problem, warm)
    jax.block_until_ready(sol.tf)
    ours_s = (time.perf_counter() - t0) / args.batch
    success = np.asarray(sol.success)

    scipy_ok, scipy_cost, t0 = [], [], time.perf_counter()
    for x in x0[: args.scipy_count].astype(np.float64):
        r = space_marching(x, tf_guess=24.0, K=60)
        scipy_ok.append(r.success)
        scipy_cost.append(r.result.cost if r.success else np.nan)
    scipy_s = (time.perf_counter() - t0) / max(1, args.scipy_count)
    cost = np.asarray(sol.cost)[: args.scipy_count]
    fast = np.asarray(sol.fast_path)
    steps = np.asarray(sol.homotopy_steps)
    k = warm.neighbours
    solves = np.where(fast, k * (steps + 2), problem.homotopy.n_candidates * (steps + 1)
                      + (k * 2 if warm.library is not None else 0))
    both = np.asarray(scipy_ok, bool) & success[: args.scipy_count]
    out = {
        "batch": args.batch,
        "dtype": args.dtype,
        "options": options,
        "s_per_path": ours_s,
        "success_rate": float(success.mean()),
        "scipy_s_per_path": scipy_s,
        "scipy_success_rate": float(np.mean(scipy_ok)) if scipy_ok else float("nan"),
        "ratio": scipy_s / ours_s,
        "scipy_count": args.scipy_count,
        "max_cost_excess_over_scipy": float(np.max((cost - np.asarray(scipy_cost))[both] / cost[both]))
        if both.any() else float("nan"),
        "mean_homotopy_steps": float(np.asarray(sol.homotopy_steps)[success].mean()),
        "mean_iterations": float(np.asarray(sol.iterations)[success].mean()),
        "failures": {r: int(n) for r, n in zip(*np.unique(np.asarray(sol.reasons)[~success], return_counts=True))},
        "fast_path_rate": float(fast.mean()),
        "solves_per_path": float(solves.mean()),
        "compile_s": compile_s,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "device": jax.devices()[0].platform,
        "execution": execution.describe(),
    }
    print(f"landing_jax: {ours_s:.3f} s/path, success {out['success_rate']:.3f} (batch {args.batch})")
    print(f"scipy Alg.3: {scipy_s:.3f} s/path, success {out['scipy_success_rate']:.3f} "
          f"({args.scipy_count} states); ratio {out['ratio']:.1f}x")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1))
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
