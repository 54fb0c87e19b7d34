"""A notebook user's first landing: `landing_jax.solve` of one state in a fresh process.

    JAX_COMPILATION_CACHE_DIR=$(mktemp -d) python experiments/first_landing.py

Times the first call, on the state of README.md's example (compilation included: run it with
an empty compilation cache, as above, for a cold start), and a second call on another state
(the same compiled program).
Like a notebook, it uses the library as imported, on one device. The last printed line is one
JSON object.
"""

import json
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import landing_jax  # noqa: E402
from landing_jax.models import sample_initial_states  # noqa: E402


def main() -> int:
    x0 = np.array(sample_initial_states(jax.random.key(11), 2))
    x0[0] = [3.0, -2.0, 40.0, 0.1, 0.0, -0.2, 0.1, -0.1, 0.5, 0.0, 0.0, 0.0]  # README.md
    t0 = time.perf_counter()
    first = landing_jax.solve(x0[0])
    jax.block_until_ready(first.tf)
    first_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    second = landing_jax.solve(x0[1])
    jax.block_until_ready(second.tf)
    second_s = time.perf_counter() - t0
    out = {"first_call_s": first_s, "second_call_s": second_s,
           "success": [bool(first.success[0]), bool(second.success[0])],
           "fast_path": [bool(first.fast_path[0]), bool(second.fast_path[0])],
           "tf": [float(first.tf[0]), float(second.tf[0])],
           "cost": [float(first.cost[0]), float(second.cost[0])]}
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
