"""Choosing `MassAdaptiveFeedback`'s gains on training-side states (docs/control.md, "Robustness").

    python experiments/control/adaptive_gains.py --out OUT --n 512 --seed 52591

Flies the shipped controller inside `MassAdaptiveFeedback` with each observer / adaptation gain
pair of `--gains` (l:gamma, comma-separated) on plants 0.7-1.3 times the model's mass, from `--n`
uniform S0 states of seed `--seed` (52591: a training-side seed of the sampling loop's range,
never the evaluation's 25025), and, as the baseline, the controller alone at each mass.
Writes OUT/adaptive_gains.json and prints one line per (gains, mass): landed, status counts
(landed, timeout, crashed, diverged, bad input, step limit), the lowest altitude of a landed
flight and the median estimated mass at landing.
"""

import argparse
import json
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from landing_jax.control import ClosedLoopSimulator, MassAdaptiveFeedback, default_controller  # noqa: E402
from landing_jax.models import Quadrotor, sample_initial_states  # noqa: E402


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="results/adaptive_gains")
    parser.add_argument("--n", type=int, default=512)
    parser.add_argument("--seed", type=int, default=52591)
    parser.add_argument("--gains", default="4:0.01,8:0.04,16:0.16,24:0.36,32:0.64")
    parser.add_argument("--masses", default="0.7,0.8,0.9,1.1,1.2,1.3")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    x0 = np.asarray(sample_initial_states(jax.random.key(args.seed), args.n))
    net = default_controller()
    scales = [float(s) for s in args.masses.split(",")]
    rows = []
    candidates = [("none", None)] + [(g, tuple(float(v) for v in g.split(":"))) for g in args.gains.split(",")]
    for label, gains in candidates:
        controller = net if gains is None else MassAdaptiveFeedback(net, Quadrotor(), observer_gain=gains[0],
                                                                    adaptation_gain=gains[1])
        for scale in scales:
            start = time.perf_counter()
            f = ClosedLoopSimulator(Quadrotor(mass=2.0 * scale))(controller, x0)
            landed = np.asarray(f.landed)
            row = {"gains": label, "mass_scale": scale, "n": args.n, "landed": int(landed.sum()),
                   "status_counts": np.bincount(np.asarray(f.status), minlength=6).tolist(),
                   "min_z_landed": float(np.min(np.asarray(f.min_z)[landed])) if landed.any() else None,
                   "seconds": time.perf_counter() - start}
            if gains is not None and landed.any():
                row["estimated_mass_median"] = float(np.median(controller.estimated_mass(
                    np.asarray(f.controller_state)[landed])))
            rows.append(row)
            print(json.dumps(row), flush=True)
    (out / "adaptive_gains.json").write_text(json.dumps({"seed": args.seed, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
