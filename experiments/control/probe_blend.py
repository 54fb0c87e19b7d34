"""Which terminal regulator and blend radii to ship: a measurement on training-side states.

    python experiments/control/probe_blend.py --controller WORK/round_4/controller.eqx --n 256

The blend is not trained (only the MLP is), so it can be chosen after training. Flies `--n`
uniform S0 states of seed `--seed` (52590: a training-side seed, never an evaluation seed) with
the controller's network and each hover LQR (state weights on z and the body vertical velocity w)
and blend radii, and prints landed %, status counts and the mean landing time.
"""

import argparse

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from landing_jax.control import ClosedLoopSimulator, hover_lqr, load_controller, with_terminal_regulator  # noqa: E402
from landing_jax.models import Quadrotor, sample_initial_states  # noqa: E402


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--controller", required=True)
    p.add_argument("--n", type=int, default=256)
    p.add_argument("--seed", type=int, default=52590)
    p.add_argument("--weights", default="1:1,10:10,30:30", help="z:w state weights of the LQR")
    p.add_argument("--radii", default="0.05:0.2,0.1:0.4,0.2:0.8")
    p.add_argument("--mass", type=float, default=1.0)
    p.add_argument("--starts", default="", help="a dataset folder of the loop (e.g. WORK/round_1/starts): fly "
                   "its first --n states and report the cost over the optimal cost too")
    args = p.parse_args()
    net = load_controller(args.controller)
    model = Quadrotor()
    x0 = np.asarray(sample_initial_states(jax.random.key(args.seed), args.n))
    opt = None
    if args.starts:
        from landing_jax.data import load_dataset

        data = load_dataset(args.starts)
        x0 = np.asarray(data["x0"])[: args.n]
        opt = np.where(data["success"], data["cost"], np.nan)[: args.n]
    sim = ClosedLoopSimulator(Quadrotor(mass=2.0 * args.mass))
    for weights in args.weights.split(","):
        qz, qw = map(float, weights.split(":"))
        q = np.ones(12)
        q[2], q[5] = qz, qw
        lqr = hover_lqr(model, state_weight=q)
        for radii in args.radii.split(","):
            inner, outer = map(float, radii.split(":"))
            f = sim(with_terminal_regulator(net, (inner, outer), lqr), x0)
            landed = np.asarray(f.landed)
            print(f"LQR z:w {weights} radii {radii}: landed {landed.mean():.1%}, status "
                  f"{np.bincount(np.asarray(f.status), minlength=6).tolist()}, "
                  f"t_land {np.mean(np.asarray(f.t_end)[landed]) if landed.any() else np.nan:.2f} s"
                  + ("" if opt is None else _ratios(np.asarray(f.cost), opt, landed)), flush=True)


def _ratios(cost, opt, landed):
    both = landed & np.isfinite(opt)
    r = cost[both] / opt[both]
    return f", cost/optimal mean {r.mean():.4f} p99 {np.percentile(r, 99):.4f}" if r.size else ""


if __name__ == "__main__":
    main()
