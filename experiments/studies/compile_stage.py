"""One stage of the fast path lowered and compiled by itself, with XLA options given to that
compile only: where its compile time goes (issue 27).

    python experiments/studies/compile_stage.py front                      # the shipped execution
    python experiments/studies/compile_stage.py front --rows 32            # programs of 32 rows
    python experiments/studies/compile_stage.py front --options '{"xla_backend_optimization_level": 0}'
    python experiments/studies/compile_stage.py front --trig libm          # Quadrotor.trig
    python experiments/studies/compile_stage.py front --options '{}' \
        --options '{"xla_backend_optimization_level": 0, "xla_cpu_use_fusion_emitters": false}'

Prints one JSON line: the seconds of tracing and lowering, and of XLA's compile; the size of the
lowered program (characters, `while` loops, and the call sites of the staircase kernels: one
factorisation site per traced Newton body); the bytes of the serialized executable (what the
cache folder stores); and, for `front`, the seconds of three runs of the
compiled program on 64 S0 states of this study's own seed (in programs of `--rows` rows) and
how many of the last program's rows it solved (the same for every option where the options
change no answer). Nothing is read from or written to the cache folder.

With several `--options`, the stage is lowered once and compiled with each set in turn, one
JSON line per compile: consecutive processes of one compile move by more than 1.2x on this
machine, so options are compared side by side. (Each set once: JAX keeps a compiled executable
in memory by its program and options, so compiling the same set again in a process costs nothing.)
"""

import argparse
import collections
import dataclasses
import json
import re
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from jax.experimental import serialize_executable  # noqa: E402

from landing_jax.models import sample_initial_states  # noqa: E402
from landing_jax.pipeline import default_execution  # noqa: E402
from landing_jax.pipeline._solve import _UNSET, LandingPipeline, Stages, _resolve  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("stage", choices=["screen", "front", "assess", "conclude", "refine", "full"])
    parser.add_argument("--rows", type=int, help="rows per program (default: the shipped execution's)")
    parser.add_argument("--options", action="append", help="XLA compile options as JSON (this compile only); "
                        "several: compiled in turn")
    parser.add_argument("--trig", choices=["polynomial", "libm"], help="Quadrotor.trig (default: shipped)")
    parser.add_argument("--seed", type=int, default=4001)
    args = parser.parse_args(argv)
    variants = [json.loads(text) for text in (args.options or ["{}"])]
    execution = default_execution()
    if args.rows:
        execution = dataclasses.replace(execution, rows=args.rows)
    execution = dataclasses.replace(execution, cache=None)
    problem, warm, execution = _resolve(None, None, execution, _UNSET)
    if args.trig:
        problem = dataclasses.replace(problem, model=problem.model.with_trig(args.trig))
    pipeline = LandingPipeline(problem, warm, execution.linear_solver, execution.compaction)
    stages = Stages(pipeline, execution, jnp.float64)
    prog = stages.programs[args.stage]

    t0 = time.perf_counter()
    lowered = jax.jit(prog._flat).lower(*prog._avals)
    text = lowered.as_text()
    lower_s = round(time.perf_counter() - t0, 2)
    calls = collections.Counter(re.findall(r"custom_call @(\w+)\(", text))
    for options in variants:
        t1 = time.perf_counter()
        compiled = lowered.compile(compiler_options=options) if options else lowered.compile()
        t2 = time.perf_counter()
        # serialized before it first runs (an executable that has run a sort no longer serializes)
        size = len(serialize_executable.serialize(compiled)[0])
        out = {"stage": args.stage, "rows": execution.rows, "options": options, "trig": problem.model.trig,
               "lower_s": lower_s, "compile_s": round(t2 - t1, 2), "executable_bytes": size, "lowered_chars": len(text),
               "while_loops": text.count("stablehlo.while"), "kernel_calls": dict(calls)}
        if args.stage == "front":
            out.update(_run_front(prog, compiled, stages, execution.rows, args.seed))
        print(json.dumps(out), flush=True)
    return 0


def _run_front(prog, compiled, stages, rows, seed) -> dict:
    prog._compiled, prog.source = compiled, "this study"
    x0 = np.asarray(sample_initial_states(jax.random.key(seed), 64))
    turn, budget = np.zeros(rows, np.int32), np.full(rows, stages.full_budget, np.int32)
    own = np.full((rows, 13), np.nan)
    runs = []
    for _ in range(3):
        start = time.perf_counter()
        for s in range(0, 64, rows):
            c = prog(stages.search, x0[s : s + rows], turn, budget, own)
        runs.append(round(time.perf_counter() - start, 3))
    return {"run_64_s": runs, "last_program_solved": int((np.asarray(c.status) == 0).sum())}


if __name__ == "__main__":
    raise SystemExit(main())
