"""Does this version give the answers of the pipeline before the rewrite (a518fcb)? (docs/results.md,
"The cheapest extremal"; issue 28's "behaviour unchanged").

    python experiments/studies/same_answers.py solve --way oldrule --out new_oldrule.npz
    python experiments/studies/same_answers.py solve --way shipped --out new_shipped.npz
    git worktree add ../old a518fcb
    (cd ../old && PYTHONPATH=. python ../main/experiments/studies/same_answers.py solve --way old --out old.npz)
    (cd ../old && PYTHONPATH=. python ../main/experiments/studies/same_answers.py solve --way old32 --out old32.npz)
    python experiments/studies/same_answers.py compare new_oldrule.npz old.npz

`solve` solves the pipeline benchmark's 256 states (`bench_pipeline.py`: seed 7) with the
landing_jax on the path: `old` is the old version's `solve` on the whole batch, `old32` the same
in calls of 32 rows (the size of this version's programs), `oldrule` this version with the old
version's check (`ExtremalCheck(turn=1.0, tf_margin=None)`: the other-way solve from 1 rad, no
t_f margin), `shipped` this version as shipped; `first` and `oldfirst` the first fast-path
solve alone, without the check (this version) or the other-way solve (the old one).
`compare A B` counts the rows whose costs agree to 1e-12 ... 1e-4 (relative) and lists those
that differ by more than 1e-6, with the sign.
"""

import argparse
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402


def solve(way: str, out: str) -> None:
    import landing_jax
    from landing_jax.models.quadrotor import sample_initial_states

    x0 = np.asarray(sample_initial_states(jax.random.key(7), 256))
    start = time.perf_counter()
    if way == "old":
        parts = [landing_jax.solve(x0)]
    elif way == "oldfirst":  # the old version's first fast-path solve alone (no other-way solve)
        parts = [landing_jax.solve(x0, warm_other_way=1e9)]
    elif way == "first":  # this version's first fast-path solve alone (no check)
        from landing_jax import WarmStart

        parts = [landing_jax.solve(x0, warm_start=WarmStart(check=None))]
    elif way == "old32":
        parts = [landing_jax.solve(x0[i:i + 32]) for i in range(0, len(x0), 32)]
    else:
        from landing_jax import ExtremalCheck, WarmStart

        check = ExtremalCheck() if way == "shipped" else ExtremalCheck(turn=1.0, tf_margin=None)
        parts = [landing_jax.solve(x0, warm_start=WarmStart(check=check))]
    arrays = {k: np.concatenate([np.asarray(getattr(p, k)) for p in parts]) for k in ("cost", "success", "tf")}
    np.savez(out, x0=x0, **arrays)
    print(f"{way}: {int(arrays['success'].sum())}/{len(x0)} solved in {time.perf_counter() - start:.1f} s; wrote {out}")


def compare(a_path: str, b_path: str) -> None:
    a, b = np.load(a_path), np.load(b_path)
    both = a["success"] & b["success"]
    rel = (a["cost"] - b["cost"]) / np.abs(b["cost"])
    print(f"both solved: {int(both.sum())}/{len(both)}")
    for tol in (1e-12, 1e-10, 1e-8, 1e-6, 1e-4):
        print(f"  costs agree to {tol:g}: {int((np.abs(rel[both]) <= tol).sum())}")
    for i in np.flatnonzero(both & (np.abs(rel) > 1e-6)):
        print(f"  row {i}: {a_path} {'costlier' if rel[i] > 0 else 'cheaper'} by {abs(rel[i]):.3%} "
              f"({a['cost'][i]:.6f} against {b['cost'][i]:.6f})")


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("solve")
    p.add_argument("--way", required=True, choices=["old", "old32", "oldfirst", "oldrule", "shipped", "first"])
    p.add_argument("--out", required=True)
    p = sub.add_parser("compare")
    p.add_argument("a")
    p.add_argument("b")
    args = parser.parse_args()
    if args.command == "solve":
        solve(args.way, args.out)
    else:
        compare(args.a, args.b)


if __name__ == "__main__":
    main()
