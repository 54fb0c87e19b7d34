"""The quick programs' answers against the optimised ones' (issue 27; docs/history.md, 23).

    C=$(mktemp -d)
    LANDING_JAX_CACHE_DIR=$C python experiments/studies/quick_same.py quick.json   # a fresh machine
    LANDING_JAX_CACHE_DIR=$C python experiments/studies/quick_same.py optimised.json --against quick.json

16 states of this study's own seed, one `landing_jax.solve` call each, as a notebook user would:
8 uniform S0 states, and 8 outside S0 (positions 1.8x, angular rates 0.3 rad/s). On a fresh
cache folder the first calls run the unoptimised executables (`Program.quick`); the process
then waits for the background compiles, so that a second process on the same folder runs the
optimised ones. Writes (status, cost, fast path) per state and which programs had a quick
executable; with `--against`, prints each state's relative cost difference from that file.
"""

import argparse
import json

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import landing_jax  # noqa: E402
from landing_jax.models.quadrotor import sample_initial_states  # noqa: E402
from landing_jax.pipeline._programs import programs_made, wait_for_background_compiles  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out")
    parser.add_argument("--against")
    parser.add_argument("--seed", type=int, default=90817)
    args = parser.parse_args(argv)
    x = np.array(sample_initial_states(jax.random.key(args.seed), 16))
    x[8:, :3] *= 1.8  # farther and higher than S0
    x[8:, 9:12] = 0.3  # spinning
    rows = []
    for xi in x:
        s = landing_jax.solve(xi)
        rows.append((int(s.status[0]), float(s.cost[0]), bool(s.fast_path[0])))
    quick = {p["name"]: p["quick_seconds"] > 0 for p in programs_made()}
    with open(args.out, "w") as fh:
        json.dump({"rows": rows, "quick": quick}, fh)
    print(json.dumps({"quick": quick}))
    if args.against:
        with open(args.against) as fh:
            other = json.load(fh)["rows"]
        for i, (a, b) in enumerate(zip(rows, other)):
            both = a[0] == b[0] == 0
            print(i, a, b, "relative cost difference", abs(a[1] - b[1]) / abs(b[1]) if both else None)
    wait_for_background_compiles()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
