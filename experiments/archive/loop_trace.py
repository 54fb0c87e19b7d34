"""Where the cascade's time goes: each stage's seconds, and a timeline of its batched loops.

    python experiments/loop_trace.py --n 256 [--update-chunk none] [--no-trace]

Runs `landing_jax.solve`'s cascade (`solve_cascade`, shipped defaults but for the options) on
`--n` uniform states of S0 (seed 7, the states of bench_pipeline.py), once to compile and once
timed, and prints the seconds of each stage (the fast path's first and second solves, the
fallback's sub-batches). Unless `--no-trace`, a host callback at every trip of the warm march
and of every Newton loop records (time, batch size of the loop's level, running rows, rows
that ask for a new Jacobian); the table sums, per loop and batch size, the trips, the seconds
until the next trip of any loop, the mean running rows and the mean rows asking for a
Jacobian. The callbacks synchronise with the host, so the traced run is a little slower.
The last printed line is one JSON object.
"""

import argparse
import json
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from bench_solver import parse_batch_chunk  # noqa: E402

from landing_jax.bvp import _newton  # noqa: E402
from landing_jax.continuation import _warm  # noqa: E402
from landing_jax.models import sample_initial_states  # noqa: E402
from landing_jax.pipeline import _cascade, default_pipeline  # noqa: E402


def _trace(log):
    def record(kind):
        def f(batch, running, need):
            log.append((time.perf_counter(), kind, int(batch), int(running), int(need)))
        return f

    march_step, newton_step = _warm.WarmMarch.step, _newton.ChordNewton.step

    def traced_march(self, problem, c):
        jax.debug.callback(record("march"), c.running.shape[0], jnp.sum(c.running), 0)
        return march_step(self, problem, c)

    def traced_newton(self, bvp, s):
        jax.debug.callback(record(f"newton, {s.y.shape[1]} nodes"), s.done.shape[0], jnp.sum(~s.done),
                           jnp.sum(~s.done & s.refresh))
        return newton_step(self, bvp, s)

    _warm.WarmMarch.step, _newton.ChordNewton.step = traced_march, traced_newton


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--n", type=int, default=256)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--update-chunk", default="auto")
    parser.add_argument("--no-trace", action="store_true")
    args = parser.parse_args(argv)
    log, stages = [], []
    if not args.no_trace:
        _trace(log)
    stage = _cascade._stage

    def timed_stage(pipeline, x0, warm, mesh, turn=None, budget=None):
        t0 = time.perf_counter()
        out = jax.block_until_ready(stage(pipeline, x0, warm, mesh, turn, budget))
        stages.append(("fast path" if warm else "fallback", int(x0.shape[0]), time.perf_counter() - t0))
        return out

    _cascade._stage = timed_stage
    pipeline = default_pipeline(update_chunk=parse_batch_chunk(args.update_chunk))
    x0 = np.asarray(sample_initial_states(jax.random.key(args.seed), args.n))
    jax.block_until_ready(_cascade.solve_cascade(pipeline, x0).tf)
    log.clear()
    stages.clear()
    t0 = time.perf_counter()
    sol = jax.block_until_ready(_cascade.solve_cascade(pipeline, x0.copy()))
    total = time.perf_counter() - t0
    table = {}
    for event, after in zip(log, log[1:]):
        row = table.setdefault(f"{event[1]}, batch {event[2]}", [0, 0.0, 0, 0])
        row[0] += 1
        row[1] += after[0] - event[0]
        row[2] += event[3]
        row[3] += event[4]
    for key, (trips, seconds, running, need) in sorted(table.items(), key=lambda kv: -kv[1][1]):
        print(f"{key}: {trips} trips, {seconds:.2f} s, {running / trips:.1f} running, "
              f"{need / trips:.1f} asking for a Jacobian")
    print(json.dumps({"n": args.n, "update_chunk": args.update_chunk,
                      "traced": not args.no_trace, "s_per_path": total / args.n,
                      "solved": int(np.asarray(sol.success).sum()),
                      "stages": [{"stage": s, "batch": b, "seconds": round(t, 3)} for s, b, t in stages]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
