"""Verify every successful path of a dataset written by `python -m landing_jax dataset`.

    python experiments/verify_dataset.py results/dataset_128

Prints success and verification counts and the worst segment defect, landing error and cost
gap; the last line is one JSON object.
"""

import argparse
import json
import sys
from types import SimpleNamespace

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import landing_jax  # noqa: E402
from landing_jax.data import load_dataset  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("dataset")
    args = parser.parse_args(argv)
    data = load_dataset(args.dataset)
    solution = SimpleNamespace(**{k: data[k] for k in ("x0", "success", "t", "x", "lam", "cost")})
    check = landing_jax.verify(solution)
    ok = data["success"].astype(bool)
    out = {
        "paths": int(ok.size),
        "successes": int(ok.sum()),
        "verified": int(np.asarray(check.passed)[ok].sum()),
        "max_defect": float(np.nanmax(np.asarray(check.defect)[ok])),
        "max_costate_defect": float(np.nanmax(np.asarray(check.costate_defect)[ok])),
        "max_landing_error": float(np.nanmax(np.asarray(check.landing_error)[ok])),
        "max_cost_rel_gap": float(np.nanmax(np.asarray(check.cost_rel_gap)[ok])),
        "tf_range": [float(np.nanmin(data["tf"])), float(np.nanmax(data["tf"]))],
    }
    print(f"{out['verified']}/{out['successes']} successes verified ({out['paths']} paths)")
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
