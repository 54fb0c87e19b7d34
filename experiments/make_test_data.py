"""Generate tests/data/reference_solutions.npz: optimal landings solved by the SciPy baseline.

    python experiments/make_test_data.py

The tests and several experiments compare landing_jax with independent solutions of the same
problem. This script makes them with the project's SciPy baseline
(`landing_jax.baselines.scipy_quadrotor`: the paper's indirect method with
`scipy.integrate.solve_bvp`, analytic Jacobians, tol 1e-3), which never calls JAX, so the
references do not share code with the solver they check.

**States.** Drawn from `np.random.default_rng(SEED)` in three strata of the paper's initial set
S0, in this order in the file:

- `s0`: uniform in S0 (the typical problem);
- `low`: S0 with z0 in [5, 8] m: the shortest landings (t_f* of 8-9 s), which short
  continuations and short closed loops can reach;
- `high`: S0 with z0 in [90, 100] m: the hardest corner of S0. Alg. 3 with solve_bvp fails on
  many high states, so the kept `s0` states lean low; this stratum keeps the corner in the file.

Candidates of a stratum are tried in the order drawn until it holds its number of paths; a
candidate on which no method converges, or whose solution fails a check, is skipped. Every step
is deterministic, so the file is the same from run to run.

**Methods.** Each state is solved by the paper's Algorithm 3 (`space_marching`) with K in
{20, 60} steps, t_f guess 24 or the linear altitude fit, and either free-time condition; states
with |psi0| > pi/2 are also marched to psi0 -+ 2 pi (the other way round in yaw: a different
extremal, shifted back by 2 pi). Different methods can reach different extremals; the cheapest
is kept. It is then confirmed: a free-time solve for x0 itself, warm-started from the kept path
on the uniform 101-node grid, must converge to the same t_f and cost, and that solution is the
one stored. A path is stored only if that solve converged (solve_bvp status 0: collocation
residuals and boundary residuals under tol), t_f > 0, H = 0 along the path on the stored grid,
and Simpson's rule on the stored grid gives the solver's cost.

**Layout** (P paths, M = 101 grid points):

| key | shape | meaning |
| --- | --- | --- |
| x0 | (P, 12) | initial state (p, v_b, eta, w_b) |
| tf | (P,) | optimal final time |
| cost | (P,) | optimal cost, integral of 1 + abs(u - u_d)^2 (Simpson on the solver's mesh) |
| lam0 | (P, 12) | costate at t = 0 (= gradient of the value function at x0) |
| tau | (M,) | uniform grid on [0, 1], t = tf * tau |
| x, lam | (P, M, 12) | state and costate on that grid (the solver's C1 interpolant) |
| seed, sample_index | (P,) | provenance: the seed, and the candidate's index in its stratum |
| stratum | (P,) | `s0`, `low` or `high` |
| method | (P,) | the method whose extremal was kept |
| cost_spread_between_methods | (P,) | largest minus smallest cost over the methods that converged |
| meta | () | JSON: the generator's settings and the NumPy / SciPy versions |

The file is written atomically (a temporary file beside it, then `os.replace`) and byte for
byte the same for the same arrays (fixed zip timestamps).
"""

import argparse
import json
import os
import sys
import tempfile
import time
import zipfile
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
import scipy  # noqa: E402
from scipy.integrate import simpson  # noqa: E402

from landing_jax.baselines import scipy_quadrotor as sq  # noqa: E402
from landing_jax.models.quadrotor import INITIAL_SET_BOUNDS  # noqa: E402
from landing_jax.tf_predictor import REFERENCE_LINEAR_FIT  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "tests" / "data" / "reference_solutions.npz"

#: This file's own seed (no test or experiment draws from it).
SEED = 8128
#: (name, number of paths, z0 range, number of candidates drawn).
STRATA = (("s0", 10, (5.0, 100.0), 40), ("low", 4, (5.0, 8.0), 20), ("high", 2, (90.0, 100.0), 20))
TOL = 1e-3
N_GRID = 101
MARCH_STEPS = (20, 60)
TF_GUESSES = ("24", "fit")
CONDITIONS = ("scaled", "hamiltonian")
#: Acceptance of a stored path: |H| on the stored grid, and the relative gap between Simpson's
#: rule on the stored grid and the solver's cost.
MAX_HAMILTONIAN = 1e-3
MAX_COST_GAP = 2e-5
#: The confirming solve must land on the kept extremal: relative agreement of t_f and cost.
SAME_EXTREMAL = 1e-4


def draw_candidates(rng: np.random.Generator) -> list[tuple[str, int, np.ndarray]]:
    """Return (stratum, index in stratum, x0) for every candidate, in the order they are tried."""
    out = []
    for name, _, (z_low, z_high), n_candidates in STRATA:
        bounds = INITIAL_SET_BOUNDS.copy()
        bounds[2] = (z_low, z_high)
        x0 = rng.uniform(bounds[:, 0], bounds[:, 1], size=(n_candidates, bounds.shape[0]))
        out += [(name, i, x) for i, x in enumerate(x0)]
    return out


def tf_fit(x0: np.ndarray) -> float:
    """The linear altitude fit of the optimal final time (`landing_jax.tf_predictor`)."""
    c = REFERENCE_LINEAR_FIT
    return c["bias"] + c["sqrt_z"] * np.sqrt(x0[2]) + c["rho_xy"] * np.hypot(x0[0], x0[1])


def methods(x0: np.ndarray) -> list[tuple[str, int, float, str, float]]:
    """Return (label, K, t_f guess, free-time condition, yaw shift) of every method for x0."""
    shifts = [0.0]
    if abs(x0[8]) > np.pi / 2:
        shifts.append(-2 * np.pi * np.sign(x0[8]))
    out = []
    for shift in shifts:
        for k in MARCH_STEPS:
            for guess in TF_GUESSES:
                tf_guess = 24.0 if guess == "24" else tf_fit(x0)
                for condition in CONDITIONS:
                    label = f"alg3_K{k}_tf{guess}_{condition}" + ("_yaw_wrapped" if shift else "")
                    out.append((label, k, tf_guess, condition, shift))
    return out


def solve_state(x0: np.ndarray):
    """Solve x0 by every method; return (stored arrays of the cheapest, confirmed extremal, or
    None, and a one-line account)."""
    found = []
    for label, k, tf_guess, condition, shift in methods(x0):
        x0_march = x0.copy()
        x0_march[8] += shift
        with np.errstate(all="ignore"):
            res = sq.space_marching(x0_march, tf_guess=tf_guess, K=k, tol=TOL,
                                    free_time_condition=condition)
        if res.success:
            found.append((res.result.cost, label, res.result, shift))
    if not found:
        return None, "no method converged"
    costs = np.array([c for c, *_ in found])
    cost, label, best, shift = min(found, key=lambda f: f[0])

    # Confirm: solve for x0 itself from the kept path on the stored grid.
    tau = np.linspace(0.0, 1.0, N_GRID)
    y_guess = best.sol.sol(tau)
    y_guess[8] -= shift
    final = sq.solve_free_time(x0, best.tf, tau, y_guess, tol=TOL, free_time_condition="scaled")
    if not (final.success and final.tf > 0):
        return None, f"confirming solve failed: {final.message}"
    if abs(final.tf - best.tf) > SAME_EXTREMAL * best.tf or abs(final.cost - cost) > SAME_EXTREMAL * cost:
        return None, f"confirming solve left the extremal (t_f {best.tf:.6g} -> {final.tf:.6g})"

    y = final.sol.sol(tau)
    h = sq.hamiltonian(y, sq.DEFAULT_PARAMS)
    bc = np.concatenate([y[:12, 0] - x0, y[sq.TERMINAL_INDICES, -1]])
    simpson_cost = final.tf * simpson(sq.running_cost(y, sq.DEFAULT_PARAMS), x=tau)
    checks = {
        "collocation residual": float(np.max(final.sol.rms_residuals)) < TOL,
        "boundary residual": float(np.max(np.abs(bc))) < TOL,
        "hamiltonian": float(np.max(np.abs(h))) < MAX_HAMILTONIAN,
        "cost on the grid": abs(simpson_cost - final.cost) < MAX_COST_GAP * final.cost,
        "in S0": bool(np.all((x0 >= INITIAL_SET_BOUNDS[:, 0]) & (x0 <= INITIAL_SET_BOUNDS[:, 1]))),
    }
    failed = [name for name, ok in checks.items() if not ok]
    if failed:
        return None, "failed checks: " + ", ".join(failed)
    arrays = dict(tf=final.tf, cost=final.cost, lam0=y[12:, 0], x=y[:12].T, lam=y[12:].T,
                  method=label, cost_spread_between_methods=float(costs.max() - costs.min()))
    account = (f"t_f {final.tf:.4f}, cost {final.cost:.5f} ({label}; {len(found)} of "
               f"{len(methods(x0))} methods converged, spread {costs.max() - costs.min():.2g}; "
               f"max |H| {np.max(np.abs(h)):.1e})")
    return arrays, account


def write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """np.savez_compressed, atomically and with fixed zip timestamps (same arrays, same bytes)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            with zipfile.ZipFile(f, "w", compression=zipfile.ZIP_DEFLATED) as zf:
                for key, value in arrays.items():
                    info = zipfile.ZipInfo(f"{key}.npy", date_time=(1980, 1, 1, 0, 0, 0))
                    info.compress_type = zipfile.ZIP_DEFLATED
                    with zf.open(info, "w", force_zip64=True) as member:
                        np.lib.format.write_array(member, np.asanyarray(value), allow_pickle=False)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp's 0o600 is for secrets; this is a data file of the repository
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", default=str(OUT), help="the .npz to write")
    args = parser.parse_args(argv)

    start = time.perf_counter()
    wanted = {name: n for name, n, *_ in STRATA}
    rows = []
    for stratum, index, x0 in draw_candidates(np.random.default_rng(SEED)):
        if sum(r["stratum"] == stratum for r in rows) == wanted[stratum]:
            continue
        arrays, account = solve_state(x0)
        print(f"{stratum:4s} {index:2d} z0 {x0[2]:5.1f} psi0 {x0[8]:+.2f}: "
              f"{'kept' if arrays else 'skipped'}, {account}", flush=True)
        if arrays is not None:
            rows.append(dict(stratum=stratum, sample_index=index, x0=x0, **arrays))
    short = {name: n - sum(r["stratum"] == name for r in rows) for name, n in wanted.items()}
    if any(short.values()):
        raise RuntimeError(f"too few candidates converged: {short} paths missing")

    meta = dict(generator="experiments/make_test_data.py", seed=SEED, tol=TOL, n_grid=N_GRID,
                strata=[dict(name=n, paths=p, z0=z, candidates=c) for n, p, z, c in STRATA],
                march_steps=MARCH_STEPS, tf_guesses=TF_GUESSES, conditions=CONDITIONS,
                max_hamiltonian=MAX_HAMILTONIAN, max_cost_gap=MAX_COST_GAP,
                numpy=np.__version__, scipy=scipy.__version__)
    data = {key: np.stack([np.asarray(r[key]) for r in rows])
            for key in ("x0", "tf", "cost", "lam0", "x", "lam", "sample_index", "stratum", "method",
                        "cost_spread_between_methods")}
    data["tau"] = np.linspace(0.0, 1.0, N_GRID)
    data["seed"] = np.full(len(rows), SEED)
    data["meta"] = np.asarray(json.dumps(meta))
    out = Path(args.out)
    write_npz(out, data)
    print(f"wrote {out} ({len(rows)} paths, {out.stat().st_size / 1e3:.0f} kB) in "
          f"{time.perf_counter() - start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
