"""The sampling loop that trains a learned feedback on the states its own closed loops visit.

This is the initial value problem enhanced sampling of Zhang, Long, Hu, E and Han (arXiv
2209.04078), a form of DAgger (Ross, Gordon and Bagnell, 2011). A network trained on optimal
paths alone is flown on the states its own closed loop reaches; small errors take it off the
training distribution, where the errors grow. So, in rounds:

0. solve `n_initial` optimal landings from uniform S0 states and train a network on them;
1. fly the current network from `n_flights` fresh S0 states (`ClosedLoopSimulator`), and
   solve the optimal landings from those states too (`solve_starts`: more S0 paths, and each
   flight's cost over the optimal cost);
2. pick `n_per_round` of the states those flights visit, at later and later times (a share
   `late_share` of them in the last `late_window` of each flight, the rest anywhere in it);
   a share `focus_share` of them from the flights that did worst (those that did not land,
   and those whose cost ratio exceeds 1 by `ratio_scale` or more; fewer from those in between),
   the rest from all flights alike;
3. solve the optimal landings from them (`landing_jax.solve`, chunks of `chunk_size` rows) and
   add every solved path to the data;
4. train the network again on all the data (from the previous round's weights), and repeat.

Everything a round makes is written in the work folder before the next step starts, so a killed
run restarts where it stopped (`train_controller` with the same folder and configuration):

    config.json                           the configuration (a restart with another is refused)
    round_0/data/                         the round's optimal landings (dataset format)
    round_0/controller.eqx                the network trained after the round
    round_0/fit.npz                       its training losses
    round_r/flights.npz  (r >= 1)         the closed loops of round r-1's network
    round_r/starts/                       the landings solved from their initial states
    round_r/chosen.npy                    the visited states chosen
    round_r/data/                         the landings solved from them
    summary.json                          per round: data, flights landed, time spent

The seeds are the loop's own (`seed` and offsets), never those of a benchmark or test.
"""

import dataclasses
import json
import os
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ..data import generate_dataset, load_dataset, training_pairs
from ..models import Quadrotor, sample_initial_states
from ._closed_loop import ClosedLoopSimulator, FlightStatus
from ._dataset import solve_states
from ._fit import FitHistory, fit_feedback
from ._io import load_controller, save_controller
from ._network import LearnedFeedback, make_feedback_network, training_targets, with_terminal_regulator


@dataclasses.dataclass(frozen=True)
class SamplingConfig:
    """The settings of `train_controller` (all recorded in the work folder's config.json).

    **Fields:**
    - `seed`: the loop's own seed: S0 states of round 0 from `seed`, flights of round r from
      `seed + r`, the choice of visited states from `seed + 1000 + r`, network initialisation
      and minibatch order from `seed + 2000 + r`.
    - `n_initial`: optimal landings from S0 in round 0.
    - `n_rounds`: sampling rounds after round 0.
    - `n_flights`: closed loops flown per round; `n_per_round`: visited states solved per round.
    - `late_share`, `late_window`: the share of the chosen states taken in the last
      `late_window` (a fraction) of their flight's duration; the rest uniform over the flight.
    - `solve_starts`: also solve the flights' initial states (needed by `focus_share`).
    - `focus_share`, `ratio_scale`: the share of the chosen states drawn from flights in
      proportion to how badly they did: 1 for a flight that did not land, else
      min(1, (cost ratio - 1) / `ratio_scale`).
    - `chunk_size`: rows per solve.
    - `output`, `width`, `depth`, `activation`: the network (`make_feedback_network`).
    - `epochs_first`, `epochs_round`: training epochs in round 0 and in later rounds (these
      continue from the previous round's weights); `batch_size`, `learning_rate`.
    - `costate_weight`: for a costate network, the loss weight of the costates that do not
      enter the control (those that do, lambda_vz and lambda_w, get 1).
    - `terminal_inner`, `terminal_outer`: radii in |g(x)|_2 of the hover LQR blended in near the
      pad (`with_terminal_regulator`); `terminal_outer` 0 for none. The flights of the loop fly
      the network with it, so the visited states are those of the controller that is shipped.
    """

    seed: int = 52500
    n_initial: int = 2048
    n_rounds: int = 4
    n_flights: int = 512
    n_per_round: int = 1536
    late_share: float = 0.5
    late_window: float = 0.3
    solve_starts: bool = True
    focus_share: float = 0.5
    ratio_scale: float = 0.05
    chunk_size: int = 256
    output: str = "control"
    width: int = 128
    depth: int = 3
    activation: str = "tanh"
    epochs_first: int = 150
    epochs_round: int = 40
    batch_size: int = 512
    learning_rate: float = 2e-3
    costate_weight: float = 0.1
    terminal_inner: float = 0.05
    terminal_outer: float = 0.2


def _check_config(work: Path, config: SamplingConfig) -> None:
    path = work / "config.json"
    wanted = dataclasses.asdict(config)
    if path.exists():
        found = json.loads(path.read_text())
        if found != wanted:
            diff = {k: (found.get(k), v) for k, v in wanted.items() if found.get(k) != v}
            raise ValueError(f"{work} holds a run with another configuration {diff}; use another folder")
    else:
        work.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(wanted, indent=1))


def pairs_of(folders: list[Path]) -> dict[str, np.ndarray]:
    """Return the training pairs of all the dataset folders, concatenated (`training_pairs`)."""
    parts = [training_pairs(load_dataset(f)) for f in folders]
    return {k: np.concatenate([p[k] for p in parts]) for k in ("x", "control", "costate", "value")}


def choose_visited_states(times: np.ndarray, states: np.ndarray, t_end: np.ndarray, n: int, *,
                          late_share: float, late_window: float, rng: np.random.Generator,
                          badness: np.ndarray | None = None, focus_share: float = 0.0) -> np.ndarray:
    """Return n states (n, 12) visited by flights: flights drawn in turn (all, then again), each
    contributing the saved state nearest to a random time in [0, t_end] (a share `late_share`
    of them in the last `late_window` of [0, t_end]); with `badness` (B,) >= 0, a share
    `focus_share` of the n come from flights drawn with probability proportional to it.

    **Arguments:** `times` (K,) the save times, `states` (B, K, 12), `t_end` (B,) stop times.
    """
    usable = np.flatnonzero(np.isfinite(t_end) & (t_end > 0))
    if usable.size == 0:
        raise ValueError("no flight to choose states from")
    n_focus = 0
    if badness is not None and focus_share > 0:
        weight = np.where(np.isfinite(badness[usable]), np.maximum(badness[usable], 0.0), 0.0)
        if weight.sum() > 0:
            n_focus = int(round(focus_share * n))
            focus = rng.choice(usable, size=n_focus, p=weight / weight.sum())
    flights = np.resize(rng.permutation(usable), n - n_focus)
    if n_focus:
        flights = np.concatenate([flights, focus])
    flights = rng.permutation(flights)
    late = rng.random(n) < late_share
    start = np.where(late, (1.0 - late_window) * t_end[flights], 0.0)
    t = start + rng.random(n) * (t_end[flights] - start)
    k = np.clip(np.searchsorted(times, t), 0, len(times) - 1)
    chosen = states[flights, k]
    # a state at or after the stop is inf (diffrax fills it): step back to the last finite one
    for i in np.flatnonzero(~np.all(np.isfinite(chosen), axis=1)):
        finite = np.flatnonzero(np.all(np.isfinite(states[flights[i]]), axis=1))
        chosen[i] = states[flights[i], finite[-1]]
    return chosen


def _visited_states(here: Path, net, simulator, config: SamplingConfig, r: int, solve_fn, progress, record,
                    log) -> np.ndarray:
    """Round r's steps 1-2 (resumable): fly, solve the starts, choose the visited states."""
    chosen_file = here / "chosen.npy"
    if chosen_file.exists():
        return np.load(chosen_file)
    flights_file = here / "flights.npz"
    if flights_file.exists():
        with np.load(flights_file) as f:
            saved = {k: f[k] for k in f.files}
    else:
        x0 = np.asarray(sample_initial_states(jax.random.key(config.seed + r), config.n_flights))
        flights = simulator(net, x0)
        saved = {"x0": x0, **{k: np.asarray(getattr(flights, k)) for k in
                              ("landed", "status", "cost", "t_end", "landing_error", "times", "states")}}
        np.savez(flights_file, **{k: v.astype(np.float32) if k == "states" else v for k, v in saved.items()})
        record["flights_landed"] = float(saved["landed"].mean())
        record["flights_status"] = np.bincount(saved["status"], minlength=len(FlightStatus)).tolist()
        log(f"round {r}: round {r - 1}'s network landed {saved['landed'].mean():.1%} of {len(saved['landed'])} "
            f"flights (status counts {record['flights_status']})")
    badness = None
    if config.solve_starts:
        starts = load_dataset(solve_states(here / "starts", saved["x0"], seed=config.seed + r,
                                           chunk_size=config.chunk_size, solve_fn=solve_fn, progress=progress,
                                           description=f"the starts of round {r}'s flights"))
        ratio = saved["cost"] / np.where(starts["success"], starts["cost"], np.nan)
        badness = np.where(saved["landed"], np.clip((ratio - 1.0) / config.ratio_scale, 0.0, 1.0), 1.0)
        landed_ratio = ratio[saved["landed"] & np.isfinite(ratio)]
        if landed_ratio.size:
            record["flights_ratio_mean"] = float(landed_ratio.mean())
            record["flights_ratio_p99"] = float(np.percentile(landed_ratio, 99))
            log(f"round {r}: cost / optimal of the landed flights: mean {landed_ratio.mean():.4f}, "
                f"99th percentile {np.percentile(landed_ratio, 99):.4f}")
    rng = np.random.default_rng(config.seed + 1000 + r)
    chosen = choose_visited_states(saved["times"], saved["states"], saved["t_end"], config.n_per_round,
                                   late_share=config.late_share, late_window=config.late_window, rng=rng,
                                   badness=badness, focus_share=config.focus_share)
    np.save(chosen_file, chosen)
    return chosen


def train_round(pairs: dict, config: SamplingConfig, round_: int, previous: LearnedFeedback | None,
                log=print) -> tuple[LearnedFeedback, FitHistory]:
    """Train the network of one sampling round, as `train_controller` does.

    **Arguments:**
    - `pairs`: the training pairs (`pairs_of`).
    - `config`: the loop's configuration (network, epochs, seeds).
    - `round_`: the round number (it seeds the initialisation and the batches).
    - `previous`: the last round's network, trained on from its weights (`config.epochs_round`
      epochs), or None for a new network (`config.epochs_first`).
    - `log`: called with a progress line every 10 epochs.

    **Returns:** (network, `FitHistory`).
    """
    x = pairs["x"]
    targets = np.asarray(training_targets(pairs, config.output))
    key_init, key_fit = jax.random.split(jax.random.key(config.seed + 2000 + round_))
    if previous is None:
        net = make_feedback_network(x, targets, key=key_init, output=config.output, width=config.width,
                                    depth=config.depth, activation=config.activation)
        if config.terminal_outer > 0:
            # only the MLP is trained: the regulator stays as made here in every later round
            net = with_terminal_regulator(net, (config.terminal_inner, config.terminal_outer))
        epochs = config.epochs_first
    else:
        net, epochs = previous, config.epochs_round
    weight = None
    if config.output == "costate":
        weight = np.full(12, config.costate_weight)
        weight[[5, 9, 10, 11]] = 1.0

    def progress(e, loss, _):
        if e % 10 == 0 or e == epochs - 1:
            log(f"  round {round_}: epoch {e + 1}/{epochs}, loss {loss:.3e}")

    return fit_feedback(net, x, targets, key=key_fit, epochs=epochs, batch_size=config.batch_size,
                        learning_rate=config.learning_rate, output_weight=weight, progress=progress)


def train_controller(
    work_dir: str | os.PathLike,
    config: SamplingConfig = SamplingConfig(),
    *,
    progress: bool = True,
    solve_fn=None,
    log=print,
) -> LearnedFeedback:
    """Run (or resume) the sampling loop in `work_dir` and return the last round's network.

    **Arguments:**
    - `work_dir`: the work folder (its layout: this module's docstring).
    - `config`: a `SamplingConfig`.
    - `progress`: progress bars for the solves.
    - `solve_fn`: the optimal solver (default `landing_jax.solve`).
    - `log`: where progress lines go (`print`; `lambda *a: None` for none).

    **Returns:** the `LearnedFeedback` of round `config.n_rounds` (also in its controller.eqx).
    """
    work = Path(work_dir)
    _check_config(work, config)
    summary_path = work / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    simulator = ClosedLoopSimulator(Quadrotor(), n_save=601)
    folders: list[Path] = []
    net = None
    for r in range(config.n_rounds + 1):
        here = work / f"round_{r}"
        here.mkdir(exist_ok=True)
        controller_file = here / "controller.eqx"
        record = summary.get(str(r), {})
        start = time.perf_counter()
        data_dir = here / "data"
        if r == 0:
            generate_dataset(data_dir, config.n_initial, seed=config.seed, chunk_size=config.chunk_size,
                             progress=progress, **({} if solve_fn is None else {"solve_fn": solve_fn}))
        elif not (data_dir / "manifest.json").exists() or not controller_file.exists():
            chosen = _visited_states(here, net, simulator, config, r, solve_fn, progress, record, log)
            solve_states(data_dir, chosen, seed=config.seed + 1000 + r, chunk_size=config.chunk_size,
                         solve_fn=solve_fn, progress=progress, description=f"visited in round {r}")
        if r and config.solve_starts:
            folders.append(here / "starts")
        folders.append(data_dir)
        if controller_file.exists():
            net = load_controller(controller_file)
            continue
        solved = start_fit = time.perf_counter()
        pairs = pairs_of(folders)
        net, history = train_round(pairs, config, r, net, log)
        save_controller(controller_file, net)
        np.savez(here / "fit.npz", train=np.asarray(history.train))
        done = time.perf_counter()
        record.update(pairs=int(pairs["x"].shape[0]), solve_s=solved - start, fit_s=done - start_fit,
                      loss=float(history.train[-1]))
        summary[str(r)] = record
        summary_path.write_text(json.dumps(summary, indent=1))
        log(f"round {r}: trained on {pairs['x'].shape[0]} pairs in {done - start_fit:.0f} s "
            f"(final loss {float(history.train[-1]):.2e})")
    return net


def evaluate(controller, x0, plant=None, **options) -> dict[str, np.ndarray]:
    """Fly `controller` from x0 on `plant` (default `Quadrotor()`) and return the flights' per-row
    arrays (x0, landed, status, t_end, landing_error, cost, min_z) as NumPy arrays."""
    flights = ClosedLoopSimulator(Quadrotor() if plant is None else plant, **options)(controller, jnp.asarray(x0))
    return {k: np.asarray(getattr(flights, k)) for k in
            ("x0", "landed", "status", "t_end", "landing_error", "cost", "min_z")}


def train_value_baseline(work_dir: str | os.PathLike, *, seed: int = 52500, states_per_path: int = 20,
                         gradient_weight: float = 1.0, epochs: int = 300):
    """Return the paper's value-network feedback (its section 5) trained on round 0's optimal paths
    of the sampling loop in `work_dir`: a 3 x 64 tanh `ValueNetwork` on `states_per_path` states
    per path evenly spaced in time (the paper's 20), loss mse(V) + `gradient_weight` mse(grad V,
    lambda) (0: the paper's value-only loss), as a `ValueFeedback` on `Quadrotor()`."""
    from ._value_feedback import ValueFeedback, make_value_network, train_value_network

    data = load_dataset(Path(work_dir) / "round_0" / "data")
    pairs = training_pairs(data)
    m = data["t"].shape[1]
    keep = np.unique(np.round(np.linspace(0, m - 1, states_per_path)).astype(int))
    rows = (np.arange(pairs["x"].shape[0]) % m)
    mask = np.isin(rows, keep)
    x, value, costate = pairs["x"][mask], pairs["value"][mask], pairs["costate"][mask]
    key_init, key_fit = jax.random.split(jax.random.key(seed + 3000))
    net = make_value_network(x, value, key=key_init)
    net, _ = train_value_network(net, x, value, costate, key=key_fit, gradient_weight=gradient_weight,
                                 epochs=epochs)
    return ValueFeedback(Quadrotor(), net)
