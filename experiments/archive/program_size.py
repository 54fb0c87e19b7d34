"""The size of the fast path's compiled programs, as XLA receives them.

    python experiments/program_size.py --batch 4
    python experiments/program_size.py --batch 4 --compile

Lowers the shipped pipeline's fast path for `--batch` states of seed 7: `warm_call` as one
program, and the three programs the cascade runs (`warm_front`, `warm_refine`,
`warm_conclude`). For each it prints the lines of StableHLO with every call inlined (XLA
inlines them, so this is what it compiles; the per-point functions such as `canonical_rhs`
appear once per call site) and the functions that take most of them. With `--compile` it also
times the compilation of the cascade's programs (no compilation cache is used) and reports the
temporary buffers each allocates per call (`temp_mb`). At code from
before the three stages (PYTHONPATH pointing at a checkout of it) it lowers `warm_call` alone.
The last line is one JSON object.
"""

import argparse
import collections
import functools
import json
import re
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import numpy as np  # noqa: E402

from landing_jax.models import sample_initial_states  # noqa: E402
from landing_jax.pipeline import default_pipeline  # noqa: E402


def inlined_lines(text: str) -> tuple[int, dict[str, int]]:
    """Return (lines of `main` with every call inlined, inlined lines per function name, with
    the numeric suffixes of JAX's private copies removed)."""
    own, calls, current = collections.Counter(), collections.defaultdict(list), None
    for line in text.split("\n"):
        m = re.match(r"\s*func\.func (?:private |public )?@([\w.\-]+)", line)
        if m:
            current = m.group(1)
        own[current] += 1
        calls[current].extend(re.findall(r"call @([\w.\-]+)", line))

    @functools.lru_cache(None)
    def size(f):
        return own[f] + sum(size(c) for c in calls[f])

    copies = collections.Counter()

    def walk(f, k):
        copies[f] += k
        for c in calls[f]:
            walk(c, k)

    sys.setrecursionlimit(100_000)
    walk("main", 1)
    by_name = collections.Counter()
    for f, k in copies.items():
        by_name[re.sub(r"_\d+$", "", f)] += own[f] * k
    return size("main"), dict(by_name.most_common(6))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument("--compile", action="store_true")
    args = parser.parse_args(argv)
    pipeline = default_pipeline()
    x0 = np.asarray(sample_initial_states(jax.random.key(7), args.batch))
    turn = np.zeros(args.batch, np.int32)
    budget = np.full(args.batch, pipeline.warm_control.full_budget(pipeline.warm_attempts), np.int32)
    # The pipeline is an argument (its arrays are inputs, as in the cascade); the later stages
    # are lowered on placeholder inputs of the shapes the earlier ones return.
    run = eqx.filter_jit(lambda p, name, *a: getattr(p, name)(*a))
    zeros = lambda tree: jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), tree)
    programs = {"warm_call": (x0, turn, budget)}
    if hasattr(pipeline, "warm_front"):  # code before the three stages has warm_call alone
        front = zeros(jax.eval_shape(lambda: pipeline.warm_front(x0, turn, budget)))
        refined = zeros(jax.eval_shape(pipeline.warm_refine, front))
        programs.update(warm_front=(x0, turn, budget), warm_refine=(front,), warm_conclude=(refined,))
    out = {"batch": args.batch}
    for name, fn_args in programs.items():
        t0 = time.perf_counter()
        lowered = run.lower(pipeline, name, *fn_args)
        lower_s = time.perf_counter() - t0
        lines, by_name = inlined_lines(lowered.as_text())
        row = {"inlined_lines": lines, "lower_s": round(lower_s, 2), "largest": by_name}
        if args.compile and (name != "warm_call" or len(programs) == 1):
            t0 = time.perf_counter()
            compiled = lowered.compile()
            row["compile_s"] = round(time.perf_counter() - t0, 2)
            # The buffers one call of the program allocates, on top of its inputs and outputs.
            row["temp_mb"] = round(compiled.compiled.memory_analysis().temp_size_in_bytes / 2**20, 1)
        print(name, json.dumps(row))
        out[name] = row
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
