"""Command line: `python -m landing_jax {solve,dataset,library,train-tf} ...` (`--help` on each)."""

import argparse
import functools
import os
import sys
from pathlib import Path

import numpy as np

from ._devices import use_host_devices

SOLUTION_KEYS = ("x0", "success", "status", "tf", "cost", "t", "x", "lam", "u", "thrust",
                 "cost_to_go", "in_initial_set", "error", "iterations", "homotopy_steps", "candidate",
                 "fast_path")


class UsageError(Exception):
    """An unusable input: the CLI exits with status 2 and this one-line reason."""


def _load_x0(path: str) -> np.ndarray:
    try:
        x0 = np.load(path, allow_pickle=False)
    except Exception as e:  # noqa: BLE001 - any unreadable file is a usage error
        raise UsageError(f"cannot read {path}: {type(e).__name__}: {e}") from None
    if not isinstance(x0, np.ndarray):
        raise UsageError(f"{path} holds an archive, not one (B, 12) or (12,) array")
    if x0.ndim == 1:
        x0 = x0[None]
    if x0.ndim != 2 or x0.shape[1] != 12 or x0.shape[0] == 0:
        raise UsageError(f"{path} holds shape {x0.shape}; expected (B, 12) or (12,)")
    if not np.issubdtype(x0.dtype, np.number):
        raise UsageError(f"{path} holds dtype {x0.dtype}; expected floating point numbers")
    return x0.astype(np.float64)


VERIFY_KEYS = ("defect", "landing_error", "cost_rel_gap", "passed")


def _solver_options(args) -> dict:
    """The solver options of the command line, as plain values (JSON-able: a dataset's manifest
    records them, and a cluster task carries them to its worker, which builds the objects)."""
    rotated = _rotated_yaw(args.rotated_yaw)
    return {"n_steps": args.n_steps, "n_nodes": args.n_nodes, "n_times": args.n_times,
            "tf_predictor": args.tf_predictor, "yaw_wrap": args.yaw_wrap,
            **({} if rotated is None else {"rotated_yaw": list(rotated)}),
            **({} if getattr(args, "library", "default") == "default"
               else {"library": None if args.library == "none" else args.library})}


@functools.cache
def _configured(n_steps=30, n_nodes=81, n_times=100, tf_predictor="default", yaw_wrap="all",
                rotated_yaw=None, library="default") -> dict:
    """`solve`'s `problem` and `warm_start` for the command line's options (made once)."""
    import dataclasses

    from .pipeline import default_problem, default_warm_start
    from .tf_predictor import default_predictor, load_predictor, reference_linear_predictor
    from .warmstart import load_library

    base = default_problem()
    if tf_predictor == "default":
        predictor = default_predictor()
    elif tf_predictor == "linear":
        predictor = reference_linear_predictor()
    else:
        try:
            predictor = load_predictor(tf_predictor)
        except (OSError, ValueError) as e:
            raise UsageError(f"cannot load the t_f predictor {tf_predictor}: {e}") from None
    homotopy = dataclasses.replace(base.homotopy, n_steps=n_steps, yaw_wrap=yaw_wrap,
                                   **({} if rotated_yaw is None else {"rotated_yaw": tuple(rotated_yaw)}))
    problem = dataclasses.replace(base, n_nodes=n_nodes, n_times=n_times, tf_predictor=predictor,
                                  homotopy=homotopy)
    warm = default_warm_start()
    if library != "default":
        try:
            warm = dataclasses.replace(warm, library=None if library is None else load_library(library))
        except (OSError, ValueError, KeyError) as e:
            raise UsageError(f"cannot load the library {library}: {e}") from None
    return {"problem": problem, "warm_start": warm}


def configured_solve(x0, solve_fn=None, **options):
    """`solve_fn(x0, problem, warm_start)` (default `landing_jax.solve`) with the problem and
    warm start that the command line's plain `options` (`_solver_options`) describe."""
    if solve_fn is None:
        from .pipeline import solve as solve_fn
    if "rotated_yaw" in options:
        options["rotated_yaw"] = tuple(options["rotated_yaw"])
    return solve_fn(x0, **_configured(**options))


def _rotated_yaw(text: str | None) -> tuple[float, ...] | None:
    """Parse --rotated-yaw: None (the shipped candidates), 'none', or comma-separated radians."""
    if text is None:
        return None
    if text.strip().lower() == "none":
        return ()
    try:
        return tuple(float(v) for v in text.split(","))
    except ValueError:
        raise UsageError(f"--rotated-yaw takes 'none' or comma-separated angles in radians, got {text!r}") from None


def _cmd_solve(args) -> int:
    import jax

    from .models.quadrotor import sample_initial_states

    if (args.x0 is None) == (args.random is None):
        raise UsageError("give exactly one of --x0 IN.npy or --random N")
    if args.x0 is not None:
        x0 = _load_x0(args.x0)
    else:
        if args.random < 1:
            raise UsageError("--random needs N >= 1")
        x0 = np.asarray(sample_initial_states(jax.random.key(args.seed), args.random))
    options = _solver_options(args)
    from ._status import status_messages
    from .data._atomic import _atomic_savez
    from .pipeline import solve_chunked, solve_verified

    chunking = {"progress": not args.no_progress}
    refined = 0
    # Every success is verified independently; those that fail are re-solved on a twice finer
    # mesh, and saved as VERIFICATION_FAILED failures if they fail again.
    run_solve = solve_chunked if args.no_verify else solve_verified
    if args.cluster:
        result = _on_cluster(args, x0=x0, solve_fn=functools.partial(configured_solve, solve_fn=run_solve),
                             options=options)
    else:
        result = configured_solve(x0, solve_fn=functools.partial(run_solve, **chunking), **options)
    if args.no_verify:
        solution = result
    else:
        solution = result.solution
        refined = int(result.refined.sum())
    out = {key: np.asarray(getattr(solution, key)) for key in SOLUTION_KEYS
           if getattr(solution, key) is not None}
    if not args.no_verify:
        out.update({f"verify_{k}": np.asarray(getattr(result.verification, k)) for k in VERIFY_KEYS})
    out["reason"] = status_messages(out["status"])
    path = Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    _atomic_savez(path, out)
    n_ok = int(out["success"].sum())
    print(f"solved {n_ok}/{len(x0)} paths; wrote {path}")
    if refined:
        print(f"re-solved {refined} paths that failed verification on a mesh of "
              f"{2 * args.n_nodes - 1} nodes")
    if not args.no_verify and n_ok:
        ok = out["success"]
        print(f"verified {int(out['verify_passed'][ok].sum())}/{n_ok} successes independently: "
              f"max segment defect {np.nanmax(out['verify_defect'][ok]):.1e}, max landing error "
              f"{np.nanmax(out['verify_landing_error'][ok]):.1e}, max cost gap "
              f"{np.nanmax(out['verify_cost_rel_gap'][ok]):.1e}")
    outside = int((~out["in_initial_set"]).sum())
    if outside:
        print(f"{outside} initial states lie outside the paper's S0 (flagged in_initial_set=False)")
    for i in np.flatnonzero(~out["success"])[:10]:
        print(f"  row {i}: {out['reason'][i]}")
    return 0


def _cmd_dataset(args) -> int:
    from .data import export_pairs, generate_dataset

    options = _solver_options(args)
    if args.cluster:
        out = _on_cluster(args, options=options)
    else:
        out = generate_dataset(args.out, args.n_paths, seed=args.seed, chunk_size=args.chunk_size,
                               progress=not args.no_progress, solve_fn=configured_solve, solve_kwargs=options)
    pairs = export_pairs(out)
    with np.load(pairs) as p:
        print(f"dataset in {out}: {int(p['n_success'])}/{args.n_paths} paths, "
              f"{p['x'].shape[0]} pairs in {pairs}")
    return 0


def _on_cluster(args, *, options, x0=None, solve_fn=None):
    """`--cluster SPEC` ("local:N" starts N worker processes here; otherwise the address of a
    running Dask scheduler to join): `dataset` generates its chunks, `solve` its batches of
    --batch-size rows with `solve_fn`, as tasks on the workers (`landing_jax.cluster`), which
    share the CLI's compilation cache. Returns what the non-cluster call returns."""
    from . import cluster

    try:
        connected = cluster.connect(args.cluster)
    except ImportError as e:
        raise UsageError(str(e)) from None
    except (ValueError, OSError) as e:
        raise UsageError(f"--cluster {args.cluster}: {e}") from None
    with connected:
        if x0 is None:
            return cluster.generate_dataset(args.out, args.n_paths, cluster=connected, seed=args.seed,
                                            chunk_size=args.chunk_size, progress=not args.no_progress,
                                            solve_fn=configured_solve, solve_kwargs=options)
        return cluster.solve_many(x0, cluster=connected, chunk_size=args.batch_size, solve_fn=solve_fn,
                                  progress=not args.no_progress, **options)


def _cmd_library(args) -> int:
    from .data import generate_dataset, load_dataset
    from .models import Quadrotor
    from .warmstart import library_from_solutions, save_library

    # The library is solved by the homotopies from the origin alone (no library: it is made
    # from scratch), with every success verified.
    generate_dataset(args.work, args.n_paths, seed=args.seed, chunk_size=args.chunk_size,
                     progress=not args.no_progress, solve_fn=configured_solve,
                     solve_kwargs={**_solver_options(args), "library": None})
    data = load_dataset(args.work)
    ok = data["success"]
    library = library_from_solutions(Quadrotor(), data["x"][ok], data["lam"][ok], data["tf"][ok],
                                     data["cost"][ok], n_nodes=args.n_nodes_stored)
    out = save_library(args.out, library)
    print(f"library of {library.size} landings ({int(ok.sum())}/{ok.size} solved) in {out}")
    return 0


def _cmd_train_tf(args) -> int:
    import jax

    from .data import load_dataset
    from .tf_predictor import fit_linear, save_predictor, train_mlp

    try:
        data = load_dataset(args.dataset)
    except (FileNotFoundError, ValueError) as e:
        raise UsageError(f"cannot load dataset {args.dataset}: {e}") from None
    ok = data["success"].astype(bool)
    x0, tf = data["x0"][ok], data["tf"][ok]
    if args.pairs:
        # Every state of an optimal path with its remaining time (principle of optimality).
        x0 = data["x"][ok].reshape(-1, 12)
        tf = (data["tf"][ok][:, None] - data["t"][ok]).reshape(-1)
        keep = tf > 1e-6
        x0, tf = x0[keep], tf[keep]
    if x0.shape[0] < 2:
        raise UsageError(f"dataset {args.dataset} has {x0.shape[0]} usable samples")
    linear = fit_linear(x0, tf)
    model, history = train_mlp(x0, tf, key=jax.random.key(args.seed), epochs=args.epochs,
                               learning_rate=args.learning_rate, batch_size=args.batch_size)
    save_predictor(args.out, model)
    lin_rmse = float(np.sqrt(np.mean((np.asarray(linear(x0)) - tf) ** 2)))
    print(f"trained on {x0.shape[0]} samples: MLP validation RMSE {history['val_rmse'][-1]:.3f} s, "
          f"linear fit RMSE {lin_rmse:.3f} s; wrote {args.out}")
    return 0


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m landing_jax", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    def solver_options(p):
        p.add_argument("--n-steps", type=int, default=30, help="space-marching steps (default 30)")
        p.add_argument("--n-nodes", type=int, default=81, help="collocation mesh nodes (default 81)")
        p.add_argument("--n-times", type=int, default=100, help="samples per returned path")
        p.add_argument("--no-progress", action="store_true", help="no progress bar")
        p.add_argument("--tf-predictor", default="default",
                       help="'default' (shipped network), 'linear' (least-squares fit) or a saved file")
        p.add_argument("--yaw-wrap", default="all", choices=("none", "predictor", "all"),
                       help="candidate homotopies that also get a copy marching the other way "
                            "round in yaw (default: all)")
        p.add_argument("--library", default="default",
                       help="solved landings for the fast path: 'default' (shipped), 'none' "
                            "(homotopies from the origin only) or a file from `library`")
        p.add_argument("--rotated-yaw", default=None,
                       help="initial yaw angles (radians, comma-separated, or 'none') of the extra "
                            "candidates solved in turned Earth axes (default: pi/2,-pi/2)")

    cluster_help = ("run on a cluster: 'local:N' starts N worker processes here, anything else is the "
                    "address of a running Dask scheduler to join (pip install -e '.[cluster]'; docs/cluster.md)")
    p = sub.add_parser("solve", help="solve landings from given or random initial states")
    p.add_argument("--x0", help=".npy file holding (B, 12) or (12,) initial states")
    p.add_argument("--random", type=int, help="solve N random states of the initial set")
    p.add_argument("--seed", type=int, default=0, help="seed for --random (default 0)")
    p.add_argument("--out", default="results/solution.npz", help="output .npz")
    p.add_argument("--batch-size", type=int, default=64,
                   help="rows per task with --cluster (default 64); without it, any batch runs "
                        "through programs of one compiled size")
    p.add_argument("--cluster", help=cluster_help + ": one task per --batch-size rows")
    p.add_argument("--no-verify", action="store_true",
                   help="skip the independent diffrax verification of each success (and the "
                        "re-solve, on a twice finer mesh, of successes that fail it)")
    solver_options(p)
    p.set_defaults(run=_cmd_solve)

    p = sub.add_parser("dataset", help="generate an optimal-trajectory dataset (chunked, resumable)")
    p.add_argument("--out", default="results/dataset", help="output folder")
    p.add_argument("--n-paths", type=int, default=300, help="random initial states (default 300)")
    p.add_argument("--seed", type=int, default=0)
    # 128: several programs per chunk (sixteen of 8 rows on a CPU), so that every core's worker
    # has one to run (measured with 32-row programs, four per chunk: 300 paths with the
    # programs cached, 26.0 s against 44.8 s with chunks of 32).
    p.add_argument("--chunk-size", type=int, default=128,
                   help="paths per chunk file (and per cluster task); default 128")
    p.add_argument("--cluster", help=cluster_help + ": one task per chunk")
    solver_options(p)
    p.set_defaults(run=_cmd_dataset)

    p = sub.add_parser("library", help="build the library of solved landings for the fast path")
    p.add_argument("--out", default="landing_jax/warmstart/default_library.npz",
                   help="output .npz (default: the library shipped in the package)")
    p.add_argument("--work", default="results/library_src",
                   help="dataset folder of the solved landings (made, resumably, if missing)")
    p.add_argument("--n-paths", type=int, default=512, help="random initial states (default 512)")
    p.add_argument("--seed", type=int, default=4242,
                   help="the library's own seed (default 4242; no test or benchmark uses it)")
    p.add_argument("--chunk-size", type=int, default=64)
    p.add_argument("--n-nodes-stored", type=int, default=41, help="nodes per stored path")
    solver_options(p)
    p.set_defaults(run=_cmd_library)

    p = sub.add_parser("train-tf", help="train the t_f network on a dataset")
    p.add_argument("--dataset", required=True, help="folder written by `dataset`")
    p.add_argument("--out", default="results/tf_mlp.eqx", help="output weight file")
    p.add_argument("--epochs", type=int, default=500)
    p.add_argument("--learning-rate", type=float, default=2e-3)
    p.add_argument("--batch-size", type=int, default=128)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--pairs", action="store_true",
                   help="train on every state of each path (time to go), not only x0")
    p.set_defaults(run=_cmd_train_tf)
    from .control._cli import add_commands
    add_commands(sub)
    return parser


def compilation_cache_dir(environ=os.environ) -> Path | None:
    """Return where the CLI keeps compiled programs between runs, or None for no cache.

    Every CLI call is a fresh process, and the pipeline takes minutes to compile on CPU, so the
    CLI turns on JAX's persistent compilation cache: in $LANDING_JAX_CACHE_DIR, by default
    $XDG_CACHE_HOME/landing_jax (~/.cache/landing_jax); LANDING_JAX_CACHE_DIR="" turns it off,
    and a cache the user configured through JAX_COMPILATION_CACHE_DIR is left alone (None).
    """
    if environ.get("JAX_COMPILATION_CACHE_DIR"):
        return None
    path = environ.get("LANDING_JAX_CACHE_DIR")
    if path is None:
        path = Path(environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "landing_jax"
    return Path(path) if str(path) else None


def _enable_compilation_cache() -> None:
    path = compilation_cache_dir()
    if path is None:
        return
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:  # an unwritable cache location only costs compile time
        print(f"warning: no compilation cache ({e})", file=sys.stderr)
        return
    import jax

    jax.config.update("jax_compilation_cache_dir", str(path))


def _use_host_devices(environ=os.environ) -> int:
    """LANDING_JAX_HOST_DEVICES=D host devices, default 1: the device set-up of the CLI and the
    experiments (`use_host_devices` with that count)."""
    text = environ.get("LANDING_JAX_HOST_DEVICES", "").strip()
    return use_host_devices(int(text) if text else 1, environ)


def run() -> int:
    """The entry point of `python -m landing_jax` and `landing-jax`: `main` on one CPU device,
    where `solve` keeps every core busy with concurrent sub-batches, which measured faster than
    host devices (docs/results.md, "Concurrent sub-batches"); LANDING_JAX_HOST_DEVICES=D asks
    for D host devices instead (`use_host_devices`), before JAX starts."""
    _use_host_devices()
    return main()


def main(argv=None) -> int:
    import jax

    # The CLI is an application: it solves in float64, the library's default precision, which
    # importing landing_jax does not enable.
    jax.config.update("jax_enable_x64", True)
    args = _parser().parse_args(argv)
    _enable_compilation_cache()
    try:
        return args.run(args)
    except UsageError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
