"""A new process on a machine that has solved: import, the first landing, then single states.

    for i in 1 2 3 4; do (cd ../before && PYTHONPATH=. python ../main/experiments/studies/has_solved.py); \
        python experiments/studies/has_solved.py; done

Run it once first so that the cache folder holds the programs (each version its own: the key
holds a hash of the sources). Times `import landing_jax`, the first landing (README's state) and
`--singles` S0 states one call each (seed 2913, this script's own). Alternate versions, one
process each, since the machine's speed drifts. One line per process: which copy of
landing_jax ran, and the seconds.
"""

import argparse
import time

t0 = time.perf_counter()
import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402

import landing_jax  # noqa: E402
from landing_jax.models import sample_initial_states  # noqa: E402

IMPORT_S = time.perf_counter() - t0
README_STATE = np.array([3.0, -2.0, 40.0, 0.1, 0.0, -0.2, 0.1, -0.1, 0.5, 0.0, 0.0, 0.0])


def timed(x):
    t = time.perf_counter()
    jax.block_until_ready(landing_jax.solve(x).cost)
    return time.perf_counter() - t


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--singles", type=int, default=6)
    args = parser.parse_args(argv)
    first = timed(README_STATE)
    singles = [timed(x) for x in np.asarray(sample_initial_states(jax.random.key(2913), args.singles))]
    print(f"{landing_jax.__file__} import {IMPORT_S:.2f} s, first landing {first:.2f} s, singles "
          + " ".join(f"{s:.2f}" for s in singles), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
