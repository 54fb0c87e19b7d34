"""Solve the training-side states used to choose the terminal blend (never an evaluation seed).

    python experiments/control/solve_select.py --out SELECT --seed 52590 --n 512

Then `python experiments/control/probe_blend.py --controller ... --starts SELECT`.
"""

import argparse

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from landing_jax.cli import compilation_cache_dir  # noqa: E402

jax.config.update("jax_compilation_cache_dir", str(compilation_cache_dir()))

from landing_jax.control import solve_states  # noqa: E402
from landing_jax.models import sample_initial_states  # noqa: E402


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--out", required=True)
    p.add_argument("--seed", type=int, default=52590)
    p.add_argument("--n", type=int, default=512)
    args = p.parse_args()
    x0 = np.asarray(sample_initial_states(jax.random.key(args.seed), args.n))
    solve_states(args.out, x0, seed=args.seed, chunk_size=256, progress=False,
                 description="blend selection, training side")


if __name__ == "__main__":
    main()
