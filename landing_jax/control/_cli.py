"""The command line of the learned feedback: `closed-loop` and `train-controller`.

    python -m landing_jax closed-loop --controller default --x0 IN.npy --out OUT.npz
    python -m landing_jax train-controller            # rebuilds the shipped controller

`add_commands(subparsers)` adds both to the parser of `landing_jax.cli`.
"""

import dataclasses
import shutil
import sys
import time
from pathlib import Path

import numpy as np

#: The arrays of a closed-loop result file, rows in input order.
FLIGHT_KEYS = ("x0", "landed", "t_land", "landing_error", "cost", "min_z", "status", "t_end")


class _UsageError(Exception):
    """An unusable input: the command prints this one-line reason and exits with status 2 (as
    `landing_jax.cli`'s own commands do; this module does not import it, which imports this)."""


def _usage_error(message: str) -> Exception:
    return _UsageError(message)


def _reporting_usage_errors(command):
    def run(args) -> int:
        try:
            return command(args)
        except _UsageError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2

    return run


def load_states(path: str) -> np.ndarray:
    """Return the (B, 12) float64 states of a .npy file holding (B, 12) or (12,); a usage error
    (exit status 2) for anything else."""
    try:
        x0 = np.load(path, allow_pickle=False)
    except Exception as e:  # noqa: BLE001 - any unreadable file is a usage error
        raise _usage_error(f"cannot read {path}: {type(e).__name__}: {e}") from None
    if not isinstance(x0, np.ndarray):
        raise _usage_error(f"{path} holds an archive, not one (B, 12) or (12,) array")
    if x0.ndim == 1:
        x0 = x0[None]
    if x0.ndim != 2 or x0.shape[1] != 12 or x0.shape[0] == 0:
        raise _usage_error(f"{path} holds shape {x0.shape}; expected (B, 12) or (12,)")
    if not np.issubdtype(x0.dtype, np.number):
        raise _usage_error(f"{path} holds dtype {x0.dtype}; expected floating point numbers")
    return x0.astype(np.float64)


def resolve_controller(name: str):
    """Return the feedback named on the command line: 'default' (the shipped learned controller),
    'value' (the shipped value-network feedback: its `control` method) or a saved file; 'mpc' is
    handled apart (it is not a state feedback)."""
    from ._io import default_controller, default_value_feedback, load_controller
    from ._value_feedback import ValueFeedback

    try:
        if name == "default":
            controller = default_controller()
        elif name == "value":
            controller = default_value_feedback()
        else:
            controller = load_controller(name)
    except (FileNotFoundError, ValueError) as e:
        raise _usage_error(f"cannot load controller {name!r}: {e}") from None
    return controller.control if isinstance(controller, ValueFeedback) else controller


def fly_controller(name: str, x0: np.ndarray, *, mass_scale: float = 1.0, t_max: float = 60.0,
                   landing_tolerance: float = 0.05, batch_size: int = 1024, adapt_mass: bool = False):
    """Return the `Flights` of the controller `name` (see `resolve_controller`, or 'mpc') from x0
    on a quadrotor `mass_scale` times as heavy as the controller's model; with `adapt_mass` the
    feedback flies inside a `MassAdaptiveFeedback` (it estimates the plant's mass online)."""
    from ..models import Quadrotor
    from ._adaptive import MassAdaptiveFeedback
    from ._closed_loop import ClosedLoopSimulator, Flights
    from ._mpc_flights import fly_mpc

    plant = Quadrotor(mass=2.0 * mass_scale)
    options = {"t_max": t_max, "landing_tolerance": landing_tolerance}
    if name == "mpc":
        if adapt_mass:
            raise _usage_error("--adapt-mass wraps a state feedback; the MPC is not one")
        return fly_mpc(x0, plant=plant, **options)
    policy = resolve_controller(name)
    if adapt_mass:
        policy = MassAdaptiveFeedback(policy, Quadrotor())
    simulator = ClosedLoopSimulator(plant, **options)
    # one compiled size for every chunk: the rows padded to a power of two, at most batch_size
    size = min(batch_size, 1 << int(np.ceil(np.log2(max(x0.shape[0], 1)))))
    parts = []
    for start in range(0, x0.shape[0], size):
        rows = x0[start:start + size]
        padded = np.concatenate([rows, np.repeat(rows[-1:], size - rows.shape[0], axis=0)])
        flights = simulator(policy, padded)
        parts.append({f.name: np.asarray(getattr(flights, f.name))[: rows.shape[0]]
                      for f in dataclasses.fields(flights) if f.name != "times"})
    joined = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    return Flights(times=np.zeros((0,)), **joined)


def _cmd_closed_loop(args) -> int:
    from ._closed_loop import flight_messages
    from ._dataset import _atomic

    if args.plant_mass_scale <= 0 or not np.isfinite(args.plant_mass_scale):
        raise _usage_error(f"--plant-mass-scale must be a positive number, got {args.plant_mass_scale}")
    x0 = load_states(args.x0)
    start = time.perf_counter()
    flights = fly_controller(args.controller, x0, mass_scale=args.plant_mass_scale, t_max=args.t_max,
                             landing_tolerance=args.landing_tolerance, adapt_mass=args.adapt_mass)
    seconds = time.perf_counter() - start
    out = {"x0": x0, "landed": np.asarray(flights.landed), "t_land": np.asarray(flights.t_land),
           "landing_error": np.asarray(flights.landing_error), "cost": np.asarray(flights.cost),
           "min_z": np.asarray(flights.min_z), "status": np.asarray(flights.status),
           "t_end": np.asarray(flights.t_end)}
    out["reason"] = flight_messages(out["status"])
    if args.adapt_mass:
        # the controller's own estimate of the plant's mass when the flight stopped
        from ._adaptive import MassAdaptiveFeedback

        out["estimated_mass"] = np.asarray(MassAdaptiveFeedback.estimated_mass(flights.controller_state))
    path = Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    _atomic(path, lambda f: np.savez(f, **out))
    landed = out["landed"]
    print(f"{args.controller}: landed {int(landed.sum())}/{len(landed)} in {seconds:.1f} s; wrote {path}")
    if landed.any():
        print(f"landed rows: mean cost {np.mean(out['cost'][landed]):.4f}, mean landing time "
              f"{np.mean(out['t_land'][landed]):.2f} s, lowest altitude {np.min(out['min_z'][landed]):.3f} m")
    for i in np.flatnonzero(~landed)[:10]:
        print(f"  row {i}: {out['reason'][i]}")
    return 0


#: The terminal blend of the shipped controller, INNER:OUTER:QZ:QW: the hover LQR with state weights
#: QZ on the altitude and QW on the body vertical velocity (1 on the rest) takes over between
#: |g(x)| = OUTER and INNER. Chosen after training on training-side states
#: (experiments/control/probe_blend.py; docs/control.md): the blend is not trained.
SHIPPED_BLEND = "0.05:0.2:10:10"


def shipped_blend(net, blend: str = SHIPPED_BLEND):
    """Return `net` with the terminal blend `blend` ("INNER:OUTER:QZ:QW", see `SHIPPED_BLEND`)."""
    from ..models import Quadrotor
    from ._lqr import hover_lqr
    from ._network import with_terminal_regulator

    try:
        inner, outer, qz, qw = (float(v) for v in blend.split(":"))
    except ValueError:
        raise _usage_error(f"--blend must be INNER:OUTER:QZ:QW or none, got {blend!r}") from None
    q = np.ones(12)
    q[2], q[5] = qz, qw
    model = net.model if isinstance(net.model, Quadrotor) else Quadrotor()
    return with_terminal_regulator(net, (inner, outer), hover_lqr(model, state_weight=q))


def _cmd_train_controller(args) -> int:
    from ._io import DEFAULT_VALUE_PATH, save_controller
    from ._sampling import SamplingConfig, train_controller, train_value_baseline

    config = SamplingConfig(seed=args.seed)
    if args.rounds is not None:
        config = dataclasses.replace(config, n_rounds=args.rounds)
    if args.quick:
        config = dataclasses.replace(config, n_initial=64, n_rounds=1, n_flights=64, n_per_round=64,
                                     chunk_size=64, width=32, depth=2, epochs_first=20, epochs_round=10)
    start = time.perf_counter()
    net = train_controller(args.work, config, progress=not args.no_progress)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if args.blend == "none":
        shutil.copyfile(Path(args.work) / f"round_{config.n_rounds}" / "controller.eqx", out)
    else:
        save_controller(out, shipped_blend(net, args.blend))
    print(f"learned controller of round {config.n_rounds} (blend {args.blend}) in {out} "
          f"({time.perf_counter() - start:.0f} s)")
    if args.value_out != "none":
        value = train_value_baseline(args.work, seed=args.seed, epochs=20 if args.quick else 300)
        save_controller(DEFAULT_VALUE_PATH if args.value_out == "default" else args.value_out, value)
        print(f"value-network feedback (the paper's section 5) in {args.value_out}")
    print(f"total {time.perf_counter() - start:.0f} s")
    return 0


def add_commands(subparsers) -> None:
    """Add the `closed-loop` and `train-controller` subcommands to `subparsers` (argparse)."""
    p = subparsers.add_parser("closed-loop", help="fly a feedback controller from given initial states")
    p.add_argument("--controller", default="default",
                   help="'default' (the shipped learned controller), 'mpc' (MPC tracking each state's "
                        "optimal path), 'value' (the shipped value-network feedback) or a saved file")
    p.add_argument("--x0", required=True, help=".npy file holding (B, 12) or (12,) initial states")
    p.add_argument("--out", default="results/closed_loop.npz", help="output .npz")
    p.add_argument("--plant-mass-scale", type=float, default=1.0,
                   help="simulate a plant this many times as heavy as the controller's model (default 1)")
    p.add_argument("--adapt-mass", action="store_true",
                   help="fly the feedback inside MassAdaptiveFeedback: it estimates the plant's mass online "
                        "and scales its thrust (the controller never reads the plant's mass)")
    p.add_argument("--t-max", type=float, default=60.0, help="time limit [s] (default 60)")
    p.add_argument("--landing-tolerance", type=float, default=0.05,
                   help="landed once |g(x)| <= this (default 0.05)")
    p.set_defaults(run=_reporting_usage_errors(_cmd_closed_loop))

    p = subparsers.add_parser("train-controller", help="train the learned feedback controller from scratch")
    p.add_argument("--work", default="results/controller_work",
                   help="work folder of the sampling loop (resumable)")
    p.add_argument("--out", default="landing_jax/control/default_controller.eqx",
                   help="output controller file (default: the one shipped in the package)")
    p.add_argument("--value-out", default="default",
                   help="where the paper's value-network feedback goes: 'default' (shipped), 'none' or a file")
    p.add_argument("--seed", type=int, default=52500, help="the loop's own seed (default 52500)")
    p.add_argument("--rounds", type=int, default=None,
                   help="sampling rounds after the first (default: SamplingConfig's, 4)")
    p.add_argument("--blend", default=SHIPPED_BLEND,
                   help=f"terminal LQR blend of the written controller, INNER:OUTER:QZ:QW, or 'none' for the "
                        f"loop's own (default {SHIPPED_BLEND})")
    p.add_argument("--quick", action="store_true", help="a tiny run (64 paths, small network) to try it out")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(run=_reporting_usage_errors(_cmd_train_controller))
