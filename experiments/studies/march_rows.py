"""The rows where the shipped warm march and the 41-node march with the adapted final mesh differ
(docs/history.md, 20.4).

    python experiments/studies/march_rows.py ce_2907.npz

On a study's states (written by `cheapest_extremal.py`), in one process: `landing_jax.solve`
with the shipped `WarmStart()` and with `WarmStart(nodes=41, adapt_mesh=True)`, every success
checked by `landing_jax.verify`. Prints one line per row that either leaves unverified, or
whose costs differ by more than `--rel` (relative): per variant success, verified, cost,
segment defect, yaw turn and t_f, and the study's full pipeline (verified, cost).
"""

import argparse

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import landing_jax  # noqa: E402
from landing_jax.pipeline import WarmStart  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("study")
    parser.add_argument("--rel", type=float, default=1e-4)
    args = parser.parse_args(argv)
    data = np.load(args.study)
    x0 = data["x0"]
    out = {}
    for name, warm in (("31", WarmStart()), ("41", WarmStart(nodes=41, adapt_mesh=True))):
        sol = landing_jax.solve(x0, warm_start=warm)
        report = landing_jax.verify(sol)
        x = np.asarray(sol.x)
        out[name] = dict(ok=np.asarray(sol.success), verified=np.asarray(report.passed), cost=np.asarray(sol.cost),
                         defect=np.asarray(report.defect), turn=x[:, -1, 8] - x[:, 0, 8], tf=np.asarray(sol.tf))
    a, b = out["31"], out["41"]
    differ = ~a["verified"] | ~b["verified"] | (np.abs(a["cost"] - b["cost"]) > args.rel * b["cost"])
    for r in np.flatnonzero(differ):
        line = [f"row {r}"]
        for name, o in out.items():
            line.append(f"{name}: success {o['ok'][r]} verified {o['verified'][r]} cost {o['cost'][r]:.9f} "
                        f"defect {o['defect'][r]:.3g} turn {o['turn'][r]:.3f} tf {o['tf'][r]:.3f}")
        line.append(f"full: verified {data['full_verified'][r]} cost {data['full_cost'][r]:.9f}")
        print(" | ".join(line), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
