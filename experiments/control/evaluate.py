"""Issue 25's evaluation: learned feedback, MPC and value feedback on the same uniform S0 states.

    python experiments/control/evaluate.py --work results/controller_work --out results/control --mass

On `--n` (1000) uniform S0 states of seed `--seed` (25025: no test, benchmark or training run
uses it), it

1. solves the optimal landings (`landing_jax.solve`, chunks of 256, stored resumably in
   OUT/optimal_<seed>/ in the dataset format);
2. flies every controller named (`--controllers`, default: the learned controller of every
   round in WORK, the shipped one, and the shipped value feedback; `mpc` on the first
   `--mpc-subset` states) with `ClosedLoopSimulator` (t_max 60 s, landed when |g(x)| <= 0.05
   with z >= -0.05 m all along);
3. reports per controller: landed %, and over the rows that landed (and whose optimum was
   solved) the closed-loop cost / optimal cost (mean, 99th percentile, max);
4. with `--mass` also the plant 10% heavier and 10% lighter, with `--tight` the landed rate at
   |g(x)| <= 0.01; with `--mass-optimal` the wrong-mass rows' cost ratios are taken against
   the optimal landings of the wrong-mass plant itself (solved into OUT/optimal_<seed>_mass_<s>/).

A controller name with the suffix `+adaptive` (e.g. `default+adaptive`) flies that feedback
inside `MassAdaptiveFeedback` (it estimates the plant's mass online and scales its thrust).

Writes OUT/evaluation.json (every number) and OUT/table.md (the table of docs/control.md), and
prints the table.
"""

import argparse
import json
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from landing_jax.cli import compilation_cache_dir  # noqa: E402

# the CLI's own cache: the solver's compiled programs are loaded, not compiled again
jax.config.update("jax_compilation_cache_dir", str(compilation_cache_dir()))

import landing_jax  # noqa: E402
from landing_jax import LandingProblem  # noqa: E402
from landing_jax.control import (  # noqa: E402
    SHIPPED_BLEND,
    ClosedLoopSimulator,
    MassAdaptiveFeedback,
    default_controller,
    default_value_feedback,
    fly_mpc,
    load_controller,
    shipped_blend,
    solve_states,
)
from landing_jax.data import load_dataset  # noqa: E402
from landing_jax.models import Quadrotor, sample_initial_states  # noqa: E402


def optimal(out: Path, x0: np.ndarray, seed: int, mass_scale: float = 1.0) -> dict:
    if mass_scale == 1.0:
        folder, solve_fn, what = out / f"optimal_{seed}", None, ""
    else:
        problem = LandingProblem(model=Quadrotor(mass=2.0 * mass_scale))
        folder, what = out / f"optimal_{seed}_mass_{mass_scale}", f", plant mass x{mass_scale}"

        def solve_fn(x):
            return landing_jax.solve(x, problem)
    folder = solve_states(folder, x0, seed=seed, chunk_size=256, progress=False, solve_fn=solve_fn,
                          description=f"uniform S0, seed {seed}{what}")
    data = load_dataset(folder)
    return {"cost": np.where(data["success"], data["cost"], np.nan), "tf": data["tf"], "success": data["success"]}


def stats(flights: dict, opt_cost: np.ndarray) -> dict:
    landed = flights["landed"]
    both = landed & np.isfinite(opt_cost)
    ratio = flights["cost"][both] / opt_cost[both]
    out = {"n": int(landed.size), "landed": float(landed.mean()), "n_landed": int(landed.sum()),
           "status_counts": np.bincount(flights["status"], minlength=6).tolist()}
    if ratio.size:
        out.update(ratio_mean=float(ratio.mean()), ratio_p99=float(np.percentile(ratio, 99)),
                   ratio_max=float(ratio.max()), ratio_median=float(np.median(ratio)),
                   ratio_below_1=int((ratio < 1).sum()), min_z=float(np.min(flights["min_z"][landed])),
                   t_land_mean=float(np.mean(flights["t_end"][landed])))
    return out


def fly(policy, x0, plant=None, **options) -> dict:
    sim = ClosedLoopSimulator(Quadrotor() if plant is None else plant, **options)
    start = time.perf_counter()
    f = sim(policy, x0)
    f.cost.block_until_ready()
    seconds = time.perf_counter() - start
    out = {k: np.asarray(getattr(f, k)) for k in ("landed", "status", "t_end", "landing_error", "cost", "min_z")}
    out["seconds"] = seconds
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work", default="results/controller_work")
    parser.add_argument("--out", default="results/control")
    parser.add_argument("--n", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=25025)
    parser.add_argument("--controllers", default="rounds,default,value",
                        help="comma-separated: 'rounds' (every round of WORK), 'default', 'value', 'mpc', files")
    parser.add_argument("--mpc-subset", type=int, default=100)
    parser.add_argument("--mass", action="store_true", help="also fly the plant 10%% heavier and lighter")
    parser.add_argument("--blend", default=SHIPPED_BLEND,
                        help="terminal blend INNER:OUTER:QZ:QW given to every round's network ('none': its own)")
    parser.add_argument("--tight", action="store_true", help="also the landed rate at |g(x)| <= 0.01")
    parser.add_argument("--mass-optimal", action="store_true",
                        help="with --mass: cost ratios against the wrong-mass plant's own optimal landings")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    x0 = np.asarray(sample_initial_states(jax.random.key(args.seed), args.n))
    opt = optimal(out, x0, args.seed)
    print(f"optimal: {int(opt['success'].sum())}/{args.n} solved, mean cost {np.nanmean(opt['cost']):.4f}", flush=True)
    results_path = out / "evaluation.json"
    results = json.loads(results_path.read_text()) if results_path.exists() else {}
    results["optimal"] = {"n": args.n, "seed": args.seed, "solved": int(opt["success"].sum()),
                          "cost_mean": float(np.nanmean(opt["cost"]))}
    names = []
    for name in args.controllers.split(","):
        if name == "rounds":
            rounds = sorted(Path(args.work).glob("round_*/controller.eqx"), key=lambda p: p.parent.name[6:])
            names += [str(p) for p in rounds]
        else:
            names.append(name)
    mass_opt = {}
    if args.mass:
        for scale in (1.1, 0.9):
            if args.mass_optimal:
                mass_opt[scale] = optimal(out, x0, args.seed, scale)
                results[f"optimal_mass_{scale}"] = {"solved": int(mass_opt[scale]["success"].sum()),
                                                    "cost_mean": float(np.nanmean(mass_opt[scale]["cost"]))}
                print(f"optimal, mass x{scale}: {results[f'optimal_mass_{scale}']}", flush=True)
            else:
                mass_opt[scale] = opt
    summary_path = Path(args.work) / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    for name in names:
        if name == "mpc":
            n = args.mpc_subset
            start = time.perf_counter()
            f = fly_mpc(x0[:n])
            seconds = time.perf_counter() - start
            flights = {k: np.asarray(getattr(f, k)) for k in ("landed", "status", "t_end", "landing_error", "cost",
                                                               "min_z")}
            entry = stats(flights, opt["cost"][:n])
            entry.update(seconds=seconds, subset=n)
            if args.mass:
                for scale in (1.1, 0.9):
                    f = fly_mpc(x0[:n], plant=Quadrotor(mass=2.0 * scale))
                    entry[f"mass_{scale}"] = stats({k: np.asarray(getattr(f, k)) for k in
                                                    ("landed", "status", "t_end", "landing_error", "cost",
                                                     "min_z")}, opt["cost"][:n])
            results[name] = entry
            print(name, json.dumps(entry), flush=True)
            results_path.write_text(json.dumps(results, indent=1))
            continue
        base, adaptive = name.removesuffix("+adaptive"), name.endswith("+adaptive")
        if base == "default":
            policy = default_controller()
        elif base == "value":
            policy = default_value_feedback().control
        else:
            policy = load_controller(base)
            if args.blend != "none" and base.endswith("controller.eqx"):
                # a round's network with the shipped terminal blend (the loop's own flights used
                # the blend of its configuration)
                policy = shipped_blend(policy, args.blend)
        if adaptive:
            policy = MassAdaptiveFeedback(policy, Quadrotor())
        flights = fly(policy, x0)
        entry = stats(flights, opt["cost"])
        entry["seconds"] = flights["seconds"]
        if base.endswith("controller.eqx"):
            r = Path(base).parent.name[6:]
            entry["round"] = r
            entry["blend"] = args.blend
            entry["pairs"] = summary.get(r, {}).get("pairs")
            if entry["pairs"] is None and (Path(base).parent / "pairs.txt").exists():
                entry["pairs"] = int((Path(base).parent / "pairs.txt").read_text())
        if args.tight:
            tight = fly(policy, x0, landing_tolerance=0.01)
            entry["tight"] = stats(tight, opt["cost"])
        if args.mass:
            for scale in (1.1, 0.9):
                entry[f"mass_{scale}"] = stats(fly(policy, x0, plant=Quadrotor(mass=2.0 * scale)),
                                               mass_opt[scale]["cost"])
                entry[f"mass_{scale}"]["ratio_against"] = "own plant" if args.mass_optimal else "nominal plant"
        results[name] = entry
        print(name, json.dumps(entry), flush=True)
        results_path.write_text(json.dumps(results, indent=1))
    results_path.write_text(json.dumps(results, indent=1))
    table = markdown_table(results)
    (out / "table.md").write_text(table)
    print(table)


def _pct(entry, key=None):
    e = entry if key is None else entry.get(key)
    return "" if e is None else f"{100 * e['landed']:.1f}"


def markdown_table(results: dict) -> str:
    """The table of docs/control.md from the evaluation's numbers."""
    lines = ["| controller | states | landed % | mean cost / optimal | p99 cost / optimal | landed %, mass x1.1 "
             "| landed %, mass x0.9 | flight time [s] | trained on |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, e in results.items():
        if name.startswith("optimal"):
            continue
        label = f"round {e['round']}" if "round" in e else name
        data = f"{e['pairs']} pairs" if e.get("pairs") else ""
        mean = f"{e['ratio_mean']:.4f}" if "ratio_mean" in e else ""
        p99 = f"{e['ratio_p99']:.4f}" if "ratio_p99" in e else ""
        lines.append(f"| {label} | {e['n']} | {_pct(e)} | {mean} | {p99} | {_pct(e, 'mass_1.1')} "
                     f"| {_pct(e, 'mass_0.9')} | {e.get('seconds', float('nan')):.1f} | {data} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
