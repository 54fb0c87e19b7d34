"""One more sampling round whose flights fly plants with the wrong mass (issue 25's robustness goal).

    LANDING_JAX_CACHE_DIR=... python experiments/control/robust_round.py --work WORK --round 3

The sampling loop's flights fly the nominal plant, so its network never sees the states that a
heavier or lighter plant reaches: with the plant's mass 10% off, round 3's network landed 0 of
512 training-side states (docs/control.md). This round flies round `--round`'s network (with the
shipped blend) on plants of mass x1.1 and x0.9 from fresh S0 states of the loop's own seeds
(seed + 10 + r, seed + 20 + r), solves the nominal optimal landings from `--n-per-round` of the
visited states (`choose_visited_states`, as the loop), and trains the network again on all the
loop's data plus these, from round `--round`'s weights. Writes WORK/round_{r+1}m/.
"""

import argparse
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from landing_jax.control import (  # noqa: E402
    ClosedLoopSimulator,
    SamplingConfig,
    choose_visited_states,
    load_controller,
    pairs_of,
    save_controller,
    shipped_blend,  # noqa: E402
    solve_states,
    train_round,
)
from landing_jax.models import Quadrotor, sample_initial_states  # noqa: E402


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--work", required=True)
    p.add_argument("--round", type=int, default=3)
    p.add_argument("--n-flights", type=int, default=512, help="flights per mass")
    p.add_argument("--n-per-round", type=int, default=1536)
    p.add_argument("--blend", default="0.05:0.2:10:10")
    p.add_argument("--epochs", type=int, default=40)
    p.add_argument("--solve-per-mass", type=int, default=256, help="visited states solved per mass")
    args = p.parse_args()
    work = Path(args.work)
    config = SamplingConfig(epochs_round=args.epochs)
    r = args.round
    here = work / f"round_{r + 1}m"
    here.mkdir(exist_ok=True)
    net = load_controller(work / f"round_{r}" / "controller.eqx")
    policy = shipped_blend(net, args.blend)
    rng = np.random.default_rng(config.seed + 1030 + r)
    start = time.perf_counter()
    chosen_file = here / "chosen.npy"
    if not chosen_file.exists():
        parts = []
        for k, scale in enumerate((1.1, 0.9)):
            x0 = np.asarray(sample_initial_states(jax.random.key(config.seed + 10 * (k + 1) + r), args.n_flights))
            f = ClosedLoopSimulator(Quadrotor(mass=2.0 * scale), n_save=601)(policy, x0)
            landed = np.asarray(f.landed)
            print(f"mass x{scale}: round {r}'s network landed {landed.mean():.1%} of {len(landed)}", flush=True)
            parts.append(choose_visited_states(np.asarray(f.times), np.asarray(f.states), np.asarray(f.t_end),
                                               args.n_per_round // 2, late_share=config.late_share,
                                               late_window=config.late_window, rng=rng,
                                               badness=(~landed).astype(float), focus_share=config.focus_share))
        np.save(chosen_file, np.concatenate(parts))
    print(f"flights: {time.perf_counter() - start:.0f} s", flush=True)
    t = time.perf_counter()
    chosen = np.load(chosen_file)
    half = chosen.shape[0] // 2
    # the states far off S0 that a wrong-mass flight reaches solve slowly (about 1 s each on one
    # core, 70% solved): only the first `--solve-per-mass` of each mass's share are solved, each
    # share in a folder of its own (the first share's folder may also hold the chunks of a run
    # that solved all the states in one folder and was stopped: they are the same rows)
    folders_new = []
    for k, scale in enumerate((1.1, 0.9)):
        rows = chosen[k * half: k * half + args.solve_per_mass]
        folder = here / f"data_mass_{scale}"
        solve_states(folder, rows, seed=config.seed + 1030 + r, chunk_size=config.chunk_size, progress=True,
                     description=f"visited by round {r}'s network on a plant of mass x{scale}")
        folders_new.append(folder)
    print(f"solves: {time.perf_counter() - t:.0f} s", flush=True)
    folders = [work / "round_0" / "data"]
    for q in range(1, r + 1):
        folders += [work / f"round_{q}" / "starts", work / f"round_{q}" / "data"]
    t = time.perf_counter()
    pairs = pairs_of(folders + folders_new)
    net, history = train_round(pairs, config, r + 1, net, print)
    save_controller(here / "controller.eqx", net)
    np.savez(here / "fit.npz", train=np.asarray(history.train))
    (here / "pairs.txt").write_text(str(pairs["x"].shape[0]))
    print(f"trained on {pairs['x'].shape[0]} pairs in {time.perf_counter() - t:.0f} s; total "
          f"{time.perf_counter() - start:.0f} s", flush=True)


if __name__ == "__main__":
    main()
