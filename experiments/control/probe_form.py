"""Which network form and terminal blend to use: a measurement on round 0's optimal paths.

    python experiments/control/probe_form.py --data WORK/round_0/data --n 256

Trains a policy (and with --costate a costate) network on the pairs of the dataset, then flies
`--n` uniform S0 states of seed `--seed` (52501: the sampling loop's own round-1 seed, never an
evaluation seed) with several terminal LQR blends, and prints landed %, the status counts and
the flight time for each. Training-side only: no evaluation state is used.
"""

import argparse
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from landing_jax.cli import compilation_cache_dir  # noqa: E402

jax.config.update("jax_compilation_cache_dir", str(compilation_cache_dir()))

from landing_jax.control import (  # noqa: E402
    ClosedLoopSimulator,
    fit_feedback,
    make_feedback_network,
    training_targets,
    with_terminal_regulator,
)
from landing_jax.data import load_dataset, training_pairs  # noqa: E402
from landing_jax.models import Quadrotor, sample_initial_states  # noqa: E402


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--data", required=True)
    p.add_argument("--n", type=int, default=256)
    p.add_argument("--seed", type=int, default=52501)
    p.add_argument("--epochs", type=int, default=150)
    p.add_argument("--width", type=int, default=128)
    p.add_argument("--depth", type=int, default=3)
    p.add_argument("--outputs", default="control")
    p.add_argument("--radii", default="0:0,0.05:0.2,0.1:0.5,0.2:1.0")
    p.add_argument("--save", default="")
    args = p.parse_args()
    pairs = training_pairs(load_dataset(args.data))
    x0 = np.asarray(sample_initial_states(jax.random.key(args.seed), args.n))
    sim = ClosedLoopSimulator(Quadrotor())
    for output in args.outputs.split(","):
        targets = np.asarray(training_targets(pairs, output))
        k1, k2 = jax.random.split(jax.random.key(7))
        net = make_feedback_network(pairs["x"], targets, key=k1, output=output, width=args.width, depth=args.depth)
        weight = None
        if output == "costate":
            weight = np.full(12, 0.1)
            weight[[5, 9, 10, 11]] = 1.0
        t = time.perf_counter()
        net, hist = fit_feedback(net, pairs["x"], targets, key=k2, epochs=args.epochs, output_weight=weight)
        print(f"{output}: {pairs['x'].shape[0]} pairs, {args.epochs} epochs in {time.perf_counter() - t:.0f} s, "
              f"loss {float(hist.train[-1]):.3e}", flush=True)
        if args.save:
            from landing_jax.control import save_controller
            save_controller(f"{args.save}_{output}.eqx", net)
        for radii in args.radii.split(","):
            inner, outer = map(float, radii.split(":"))
            policy = with_terminal_regulator(net, (inner, outer) if outer > 0 else None)
            t = time.perf_counter()
            f = sim(policy, x0)
            f.cost.block_until_ready()
            counts = np.bincount(np.asarray(f.status), minlength=6).tolist()
            print(f"  {output} radii {radii}: landed {float(np.mean(f.landed)):.1%}, status {counts}, "
                  f"min_z(landed) {float(np.min(np.where(f.landed, f.min_z, np.inf))):.3f}, "
                  f"{time.perf_counter() - t:.0f} s", flush=True)


if __name__ == "__main__":
    main()
