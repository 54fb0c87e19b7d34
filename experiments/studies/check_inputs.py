"""What the cheapest-extremal check reads of a study's rows: turns, t_f against the t_f network, far_ratio.

    python experiments/studies/check_inputs.py ce_2904.npz --rows 325     # docs/history.md, 18

On the `shipped` rows of a study written by `cheapest_extremal.py`: how many turn by at most 1,
1 to 2 and more than 2 rad, how many land later than the t_f network predicts, how many of the
1-2 rad turns are on time, the quantiles of t_f minus the prediction, and, among the small turns
on time, the quantiles of `LandingLibrary.far_ratio` and how many are at most 1.05 and 1.15;
then each of `--rows`: its turn, t_f, prediction and ratio.
"""

import argparse

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from landing_jax.pipeline import default_problem, default_warm_start  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("study")
    parser.add_argument("--rows", type=int, nargs="*", default=[])
    args = parser.parse_args(argv)
    data = np.load(args.study)
    problem = default_problem()
    x0 = np.nan_to_num(data["x0"])
    pred = np.asarray(problem.tf_predictor(x0))
    ratio = np.asarray(default_warm_start().library.far_ratio(problem.model, x0))
    ok = data["shipped_success"]
    turn, tf = np.abs(data["shipped_turn"]), data["shipped_tf"]
    late = ok & (tf > pred)
    small, wide, far = ok & (turn <= 1), ok & (turn > 1) & (turn <= 2), ok & (turn > 2)
    on_time_small = small & ~late
    print(f"turns <= 1 rad {small.sum()}, 1-2 rad {wide.sum()} ({(wide & ~late).sum()} on time), > 2 rad "
          f"{far.sum()}; later than predicted {late.sum()} of {ok.sum()}")
    q = [0.01, 0.1, 0.5, 0.9, 0.99]
    print("t_f - predicted, quantiles", q, np.round(np.quantile((tf - pred)[ok], q), 3))
    print("far_ratio of the small turns on time, quantiles", [0.1, 0.25, 0.5, 0.75, 0.9],
          np.round(np.quantile(ratio[on_time_small], [0.1, 0.25, 0.5, 0.75, 0.9]), 3),
          f"at most 1.05: {(on_time_small & (ratio <= 1.05)).sum()}, at most 1.15: "
          f"{(on_time_small & (ratio <= 1.15)).sum()}")
    for r in args.rows:
        print(f"row {r}: turn {data['shipped_turn'][r]:+.3f} rad, t_f {tf[r]:.3f} s, predicted {pred[r]:.3f} s, "
              f"far_ratio {ratio[r]:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
