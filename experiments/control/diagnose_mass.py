"""Where a controller fails on a plant of the wrong mass: the closest approach to the pad.

    python experiments/control/diagnose_mass.py --controller WORK/round_3/controller.eqx --states WORK_SELECT

Flies the first `--n` states of a dataset folder (training-side: seed 52590 in docs/control.md)
with the network and the shipped blend on plants of mass x1.1 and x0.9, and prints each
flight's status and, for the first 4, the state of closest approach to the terminal set and the
final state.
"""

import argparse

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from landing_jax.control import (  # noqa: E402
    ClosedLoopSimulator,
    load_controller,
    shipped_blend,
)
from landing_jax.data import load_dataset  # noqa: E402
from landing_jax.models import Quadrotor  # noqa: E402


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--controller", required=True)
    p.add_argument("--states", required=True)
    p.add_argument("--n", type=int, default=16)
    p.add_argument("--blend", default="0.05:0.2:10:10")
    args = p.parse_args()
    policy = shipped_blend(load_controller(args.controller), args.blend)
    model = Quadrotor()
    x0 = np.asarray(load_dataset(args.states)["x0"])[: args.n]
    np.set_printoptions(precision=3, suppress=True, linewidth=220)
    for scale in (1.1, 0.9):
        f = ClosedLoopSimulator(Quadrotor(mass=2.0 * scale), n_save=601)(policy, x0)
        print(f"mass x{scale}: status", np.asarray(f.status))
        for i in range(4):
            states = np.asarray(f.states[i])
            states = states[np.all(np.isfinite(states), axis=1)]
            g = np.linalg.norm(np.asarray(jax.vmap(model.terminal_constraint)(states)), axis=1)
            k = int(np.argmin(g))
            print(f"  t_end {float(f.t_end[i]):.1f} s, min |g| {g[k]:.3f} at t {0.1 * k:.1f} s:", states[k],
                  "end:", np.asarray(f.x_end[i]))


if __name__ == "__main__":
    main()
