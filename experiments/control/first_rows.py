"""The shipped controller on the first 8 evaluation states (seed 25025), for the MPC row of docs/control.md.

    python experiments/control/first_rows.py OUT/optimal_25025

OUT/optimal_25025 is the optimal-landing folder that `evaluate.py --seed 25025` writes.
"""

import sys

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from landing_jax.control import ClosedLoopSimulator, default_controller  # noqa: E402
from landing_jax.data import load_dataset  # noqa: E402
from landing_jax.models import Quadrotor, sample_initial_states  # noqa: E402


def main():
    x0 = np.asarray(sample_initial_states(jax.random.key(25025), 1000))[:8]
    data = load_dataset(sys.argv[1] if len(sys.argv) > 1 else "results/control/optimal_25025")
    assert np.array_equal(np.asarray(data["x0"])[:8], x0)
    flights = ClosedLoopSimulator(Quadrotor())(default_controller(), x0)
    ratio = np.asarray(flights.cost) / np.asarray(data["cost"])[:8]
    print("landed", int(np.sum(flights.landed)), "ratio mean", ratio.mean(), "max", ratio.max())


if __name__ == "__main__":
    main()
