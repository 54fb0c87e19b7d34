"""How long 1000 closed loops take from a cold start: the `closed-loop` command in a fresh process.

    python experiments/control/timing.py --controller default --n 1000

Draws `--n` uniform S0 states of seed `--seed` (25001), writes them to OUT/x0.npy and times
`python -m landing_jax closed-loop --controller C --x0 OUT/x0.npy --out OUT/flights.npz` in a new
process with the persistent compilation cache turned off (LANDING_JAX_CACHE_DIR=""), so the
time includes starting Python, importing JAX and compiling. Prints one JSON line: the wall time,
what the command itself reports, and the landed count.
"""

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from landing_jax.models import sample_initial_states  # noqa: E402


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--controller", default="default")
    parser.add_argument("--n", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=25001)
    parser.add_argument("--out", default="results/control/timing")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    np.save(out / "x0.npy", np.asarray(sample_initial_states(jax.random.key(args.seed), args.n)))
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    env["LANDING_JAX_CACHE_DIR"] = ""
    start = time.perf_counter()
    result = subprocess.run([sys.executable, "-m", "landing_jax", "closed-loop", "--controller", args.controller,
                             "--x0", str(out / "x0.npy"), "--out", str(out / "flights.npz")],
                            capture_output=True, text=True, env=env)
    wall = time.perf_counter() - start
    if result.returncode:
        sys.exit(result.stderr)
    with np.load(out / "flights.npz") as f:
        landed = int(f["landed"].sum())
    print(json.dumps({"controller": args.controller, "n": args.n, "wall_s": wall, "landed": landed,
                      "reported": result.stdout.splitlines()[0]}))


if __name__ == "__main__":
    main()
