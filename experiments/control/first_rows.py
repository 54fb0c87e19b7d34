"""The shipped controller on the first 8 evaluation states (seed 25025), for the MPC row of docs/control.md.

    python experiments/control/first_rows.py OUT/optimal_25025
"""

import jax, numpy as np
jax.config.update("jax_enable_x64", True)
from landing_jax.control import ClosedLoopSimulator, default_controller
from landing_jax.data import load_dataset
from landing_jax.models import Quadrotor, sample_initial_states
x0 = np.asarray(sample_initial_states(jax.random.key(25025), 1000))[:8]
import sys
d = load_dataset(sys.argv[1] if len(sys.argv) > 1 else "results/control/optimal_25025")
assert np.array_equal(np.asarray(d["x0"])[:8], x0)
f = ClosedLoopSimulator(Quadrotor())(default_controller(), x0)
r = np.asarray(f.cost) / np.asarray(d["cost"])[:8]
print("landed", int(np.sum(f.landed)), "ratio mean", r.mean(), "max", r.max())
