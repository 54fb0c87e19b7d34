"""Every way into `solve`, timed in one process: a first landing, single states one at a time,
batch sizes one after another, and `jax.grad` against the forward (docs/results.md, "Every door").

    LANDING_JAX_CACHE_DIR=$(mktemp -d) python experiments/bench_doors.py            # a fresh machine
    LANDING_JAX_CACHE_DIR=~/.cache/landing_jax python experiments/bench_doors.py    # one that has solved

In order, in this one process, as a notebook user would:
1. `import landing_jax` and the first landing (README's state);
2. `--singles` more S0 states, one call each;
3. one call per batch size of `--sizes` (S0 states, a new draw each);
4. `jax.grad` of the total cost of `--grad` S0 states: its first call, then the forward and
   the gradient again (after compilation), and max |grad - lambda(0)| / max |lambda(0)|.
Reports the seconds of every call, and every compiled program of the process: where it came
from (compiled, or loaded from the cache folder) and the seconds that took, and those of its
unoptimised executable where one was compiled first (a fresh machine: `Program.quick`). The states are
this benchmark's own (seed 2701). The last printed line is one JSON object.
"""

import argparse
import json
import sys
import time

t_start = time.perf_counter()
import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import landing_jax  # noqa: E402

import_s = time.perf_counter() - t_start

from landing_jax.experimental import programs_made  # noqa: E402
from landing_jax.models import sample_initial_states  # noqa: E402
from landing_jax.pipeline import default_execution  # noqa: E402

README_STATE = np.array([3.0, -2.0, 40.0, 0.1, 0.0, -0.2, 0.1, -0.1, 0.5, 0.0, 0.0, 0.0])


def timed(fn, *args):
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    return out, time.perf_counter() - t0


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--singles", type=int, default=20)
    parser.add_argument("--sizes", default="1,3,8,20,50,100,256,1000")
    parser.add_argument("--grad", type=int, default=16)
    parser.add_argument("--seed", type=int, default=2701)
    args = parser.parse_args(argv)
    keys = iter(jax.random.split(jax.random.key(args.seed), 64))
    out = {"import_s": import_s, "execution": default_execution().describe()}

    sol, out["first_landing_s"] = timed(landing_jax.solve, README_STATE)
    out["first_landing"] = {"success": bool(sol.success[0]), "tf": float(sol.tf[0]), "cost": float(sol.cost[0]),
                            "fast_path": bool(sol.fast_path[0])}
    print(f"import {import_s:.1f} s; first landing {out['first_landing_s']:.1f} s", flush=True)

    singles = np.asarray(sample_initial_states(next(keys), args.singles))
    times, ok = [], []
    for x in singles:
        s, dt = timed(landing_jax.solve, x)
        times.append(dt)
        ok.append(bool(s.success[0]))
    out["singles_s"] = times
    out["singles_solved"] = int(sum(ok))
    if times:
        print(f"{args.singles} single states: max {max(times):.2f} s, median {np.median(times):.2f} s", flush=True)

    made_before = len([p for p in programs_made() if p["source"] == "compiled"])
    out["sizes"] = {}
    for size in [int(v) for v in args.sizes.split(",") if v]:
        x0 = np.asarray(sample_initial_states(next(keys), size))
        s, dt = timed(landing_jax.solve, x0)
        out["sizes"][size] = {"s": dt, "s_per_path": dt / size, "solved": int(np.asarray(s.success).sum())}
        print(f"batch {size}: {dt:.1f} s ({dt / size:.3f} s/path), {out['sizes'][size]['solved']}/{size} solved",
              flush=True)
    out["programs_compiled_by_the_sizes"] = len([p for p in programs_made() if p["source"] == "compiled"]) - made_before

    if args.grad:
        x0 = jnp.asarray(sample_initial_states(next(keys), args.grad))
        total = lambda x: jnp.nansum(landing_jax.solve(x).cost)
        grad_fn = jax.grad(total)
        g, out["grad_first_s"] = timed(grad_fn, x0)
        fwd, out["forward_s"] = timed(landing_jax.solve, x0)
        g, out["grad_s"] = timed(grad_fn, x0)
        out["grad_over_forward"] = out["grad_s"] / out["forward_s"]
        ok = np.asarray(fwd.success)
        lam0 = np.asarray(fwd.lam)[ok, 0]
        out["grad_rel_error"] = float(np.max(np.abs(np.asarray(g)[ok] - lam0)) / np.max(np.abs(lam0)))
        out["grad_solved"] = int(ok.sum())
        print(f"grad of {args.grad}: first {out['grad_first_s']:.1f} s; then {out['grad_s']:.2f} s against the "
              f"forward's {out['forward_s']:.2f} s ({out['grad_over_forward']:.2f}x); "
              f"|grad - lambda(0)| / |lambda(0)| = {out['grad_rel_error']:.2e}", flush=True)

    made = programs_made()
    out["programs"] = made
    # Unoptimised executables first, on a fresh machine (`Program.quick`): their compiles count too.
    out["quick_compile_s_total"] = sum(p["quick_seconds"] for p in made)
    out["compile_s_total"] = sum(p["seconds"] for p in made if p["source"] == "compiled") + out["quick_compile_s_total"]
    out["load_s_total"] = sum(p["seconds"] for p in made if p["source"] == "cache")
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
