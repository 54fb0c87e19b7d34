"""The cascade: warm starts from the library first, the homotopies from the origin after, and
the cheapest verified extremal found kept per row.

This is host-side orchestration between compiled programs (`_programs`), on concrete arrays:

1. the fast path (`front`, `refine` where some row needs it, `assess`) on every row, the rows
   in sub-batches of `Execution.rows` (one compiled size whatever the batch; the last
   sub-batch padded with NaN rows, which fail alone as bad input and cost little), run at
   once by `Execution.workers` host threads;
2. the cheapest-extremal check (`WarmStart.check`, `extra_solves`): rows whose extremal may
   not be the cheapest are solved again from library landings of another yaw-turn class,
   gathered into the same sub-batches; the cheaper verified extremal is kept; then the check's
   turn rules once more on the extremals those solves found (`second_round`);
3. the full pipeline (`full`) on the rows the fast path failed (other than bad input), and,
   per `ExtremalCheck.outside`, on the rows outside S0, in sub-batches of
   `Execution.fallback_rows`, the cheaper verified extremal kept: so reliability cannot fall
   below the full pipeline's, and each row says which path solved it (`Extremals.fast`).

The result is one `Extremals` per row, from which `conclude` makes the `LandingSolution`.
"""

import numpy as np

from .._concurrent import map_concurrently
from .._status import Status
from ..models.quadrotor import in_initial_set
from ..warmstart import TurnClass
from ._config import ExtremalCheck
from ._stages import Extremals

#: The bad-input statuses: such a row fails alone, whatever else is tried.
BAD_INPUT = (Status.INVALID_INPUT, Status.SINGULAR_ATTITUDE)


def _nan_rows(x0: np.ndarray, size: int) -> np.ndarray:
    return np.concatenate([x0, np.full((size - x0.shape[0], x0.shape[1]), np.nan, x0.dtype)])


def _take(e: Extremals, rows) -> dict:
    return {k: np.asarray(v)[rows] for k, v in vars(e).items()}


def _concat(parts: list[dict]) -> dict:
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def run_chunks(fn, x0: np.ndarray, size: int, workers: int, *extra: np.ndarray) -> dict:
    """Return `fn(chunk, *extra_chunk)` (an `Extremals`) for x0 (R, 12) in sub-batches of
    `size` rows (the last padded with NaN rows; `extra` with zeros), run `workers` at a time,
    as one dict of NumPy arrays of R rows in input order."""
    n = x0.shape[0]
    starts = list(range(0, n, size))

    def one(start):
        rows = slice(start, start + size)
        count = min(size, n - start)
        chunk = _nan_rows(x0[rows], size)
        more = [np.concatenate([a[rows], np.zeros((size - count,) + a.shape[1:], a.dtype)]) for a in extra]
        return _take(fn(chunk, *more), slice(0, count))

    return _concat(map_concurrently(one, starts, workers))


def keep_cheaper(current: dict, rows: np.ndarray, other: dict) -> np.ndarray:
    """Replace, in place, row rows[i] of `current` by row i of `other` where that is verified
    and `current`'s is not, or costs more; return the replaced rows."""
    ok = other["status"] == Status.SUCCESS
    mine_ok = current["status"][rows] == Status.SUCCESS
    better = ok & ~(mine_ok & (current["cost"][rows] <= other["cost"]))
    for key in current:
        current[key][rows[better]] = other[key][better]
    return rows[better]


def extra_solves(check, e: dict, tf_pred: np.ndarray, far_ratio: np.ndarray | None = None
                 ) -> list[tuple[np.ndarray, int]]:
    """Return the fast path's extra solves after its first: a list of (rows, turn class) (the
    `TurnClass` of the library landings they start from), per `ExtremalCheck` `check`:

    - rows whose extremal turns by more than `check.turn` in yaw: from the landings that turn
      far the other way (the mirror branch);
    - rows whose extremal turns by more than `check.mirror` (but at most `check.turn`): from
      the landings that turn the other way (`TurnClass.LEFT`, `RIGHT`), far or not, and from
      those that turn far the other way;
    - rows whose extremal turns by at most `check.mirror` and whose `far_ratio` (the library's
      `LandingLibrary.far_ratio` of each row) is at most `check.near`: from the far-turning
      landings of both sides;
    - rows whose t_f exceeds the predictor's by more than `check.tf_margin`: from the landings
      of each yaw-turn class (small, far left, far right) their extremal is not in;
    - with `check.opposite`, rows whose extremal turns by at most `check.mirror` and (where
      `check.tf_margin` is set) that are on time for it: from the landings that turn the other
      way (`TurnClass.LEFT`, `RIGHT`);
    - rows that failed (but for bad input): from the landings of every class.
    """
    status, turn, tf = e["status"], e["turn"], e["p"][:, 0]
    ok = status == Status.SUCCESS
    failed = ~ok & ~np.isin(status, BAD_INPUT)
    own = np.where(~ok, -99, TurnClass.of(turn))
    wanted = {c: failed.copy() for c in (TurnClass.SMALL, TurnClass.LEFT_FAR, TurnClass.RIGHT_FAR)}
    if check.turn is not None:
        far = ok & (np.abs(turn) > check.turn)
        wanted[TurnClass.RIGHT_FAR] |= far & (turn > 0)
        wanted[TurnClass.LEFT_FAR] |= far & (turn < 0)
    if check.mirror is not None:
        wide = ok & (np.abs(turn) > check.mirror)
        if check.turn is not None:
            wide &= np.abs(turn) <= check.turn
        wanted[TurnClass.RIGHT] = wide & (turn > 0)
        wanted[TurnClass.LEFT] = wide & (turn < 0)
        wanted[TurnClass.RIGHT_FAR] |= wide & (turn > 0)
        wanted[TurnClass.LEFT_FAR] |= wide & (turn < 0)
    if check.opposite and check.mirror is not None:
        small = ok & (np.abs(turn) <= check.mirror)
        if check.tf_margin is not None:  # the late ones are solved from the far classes already
            small &= tf <= tf_pred + check.tf_margin
        wanted[TurnClass.RIGHT] = wanted.get(TurnClass.RIGHT, False) | (small & (turn >= 0))
        wanted[TurnClass.LEFT] = wanted.get(TurnClass.LEFT, False) | (small & (turn < 0))
    if check.near is not None and far_ratio is not None:
        narrow = ok & (far_ratio <= check.near)
        if check.mirror is not None:
            narrow &= np.abs(turn) <= check.mirror
        wanted[TurnClass.LEFT_FAR] |= narrow
        wanted[TurnClass.RIGHT_FAR] |= narrow
    if check.tf_margin is not None:
        late = ok & (tf > tf_pred + check.tf_margin)
        for c in (TurnClass.SMALL, TurnClass.LEFT_FAR, TurnClass.RIGHT_FAR):
            wanted[c] |= late & (own != c)
    return [(np.flatnonzero(rows), int(c)) for c, rows in wanted.items() if rows.any()]


def second_round(check, e: dict, replaced: np.ndarray, tried: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return the second round of the check's extra solves, (rows, turn classes, trial budgets):
    the turn, mirror and opposite rules of `extra_solves` (the latter on every small turn: no
    t_f rule here) on the extremals that the first round's extra solves put in place
    (`replaced` rows of `e`), for the (row, class) pairs not solved yet
    (`tried`: {(row, class): verified} of the first round), with `check.trials`, and those
    that failed, once more with `check.retry` trials.

    Why: the rules ask about the kept extremal, and a branch found by an extra solve has mirror
    branches of its own. Row 700 of seed 2907 turns a little first, +4.75 rad from the landings
    turning far left, and its solve from those turning far right failed within 16 trials; with
    64 it lands on the mirror, -4.85 rad, 0.017% cheaper (docs/results.md, "The cheapest
    extremal").
    """
    if check.retry is None or not replaced.size:
        return np.zeros(0, np.int64), np.zeros(0, np.int32), np.zeros(0, np.int32)
    rules = ExtremalCheck(turn=check.turn, tf_margin=None, mirror=check.mirror, near=None, opposite=check.opposite)
    sub = {k: v[replaced] for k, v in e.items()}
    rows, turns, budgets = [], [], []
    for r, c in extra_solves(rules, sub, np.zeros(replaced.size)):
        for row in replaced[r]:
            key = (int(row), c)
            if not tried.get(key, False):
                rows.append(row)
                turns.append(c)
                budgets.append(check.retry if key in tried else check.trials)
    return np.asarray(rows, np.int64), np.asarray(turns, np.int32), np.asarray(budgets, np.int32)


def _own(check, e: dict, rows: np.ndarray) -> np.ndarray:
    """The (t_f, lambda(0)) of each row's extremal in `e`, against which the extra solves'
    marches are screened (`ExtremalCheck.skip_known`): NaN where the row has none, or the screen
    is off."""
    own = np.concatenate([e["p"][rows, :1], e["y"][rows, 0, 12:]], axis=1)
    keep = (e["status"][rows] == Status.SUCCESS) & check.skip_known
    return np.where(keep[:, None], own, np.nan)


#: The extra solves' statuses whose pair is done: a verified extremal, or the row's own again.
DONE = (Status.SUCCESS, Status.KNOWN_EXTREMAL)


def _ignore(part: str, **values) -> None:
    pass


def fast_path(stages, x0: np.ndarray, execution, check, tf_pred: np.ndarray,
              far_ratio: np.ndarray | None = None, record=_ignore) -> dict:
    """The fast path's extremals of x0 (B, 12): `stages.warm_rows(x0, turn, budget, own,
    workers)` on every row (`own` NaN), then the extra solves of the cheapest-extremal check in
    two rounds (`extra_solves`, `second_round`; `own` the (t_f, lambda(0)) of each row's
    extremal for `ExtremalCheck.skip_known`), each row keeping the cheapest verified extremal
    found.

    `record(part, **values)` is called after each part, for studies of where the time goes
    and what each solve buys (`experiments/studies/check_profile.py`): `"first"` with the
    first solve's extremals `e`; `"first_round"` with the (row, class) pairs `rows`, `turn`,
    `budget`, their extremals `other`, and `e` after the cheaper ones were kept; and
    `"second_round"` with the same of the second round (`again` for `other`). `e` is the
    cascade's own dict, updated in place by the next part: copy what must be kept."""
    warm = lambda x, turn, budget, own: stages.warm_rows(x, turn, budget, own, execution.workers)
    every = np.zeros(x0.shape[0], np.int32)
    e = warm(x0, every, np.full(x0.shape[0], stages.full_budget, np.int32), np.full((x0.shape[0], 13), np.nan))
    record("first", e=e)
    if check is None:
        return e
    extra = extra_solves(check, e, tf_pred, far_ratio)
    if not extra:
        return e
    # Every (row, class) pair in one pass through the programs (the class is a per-row input):
    # a class with few rows would otherwise cost a whole program call of its own.
    rows = np.concatenate([r for r, _ in extra])
    turn = np.concatenate([np.full(r.size, c, np.int32) for r, c in extra])
    budget = np.full(rows.size, check.trials, np.int32)
    other = warm(x0[rows], turn, budget, _own(check, e, rows))
    tried = dict(zip(zip(rows.tolist(), turn.tolist()), np.isin(other["status"], DONE).tolist()))
    start, replaced = 0, []
    for r, _ in extra:  # one class at a time: a row may be solved again from several
        replaced.append(keep_cheaper(e, r, {k: v[start : start + r.size] for k, v in other.items()}))
        start += r.size
    record("first_round", rows=rows, turn=turn, budget=budget, other=other, e=e)
    rows, turn, budget = second_round(check, e, np.unique(np.concatenate(replaced)), tried)
    if rows.size:
        again = warm(x0[rows], turn, budget, _own(check, e, rows))
        for c in np.unique(turn):  # a row appears at most once per class
            mine = turn == c
            keep_cheaper(e, rows[mine], {k: v[mine] for k, v in again.items()})
        record("second_round", rows=rows, turn=turn, budget=budget, other=again, e=e)
    return e


def cascade(stages, x0: np.ndarray, execution, check, tf_pred: np.ndarray, fast: bool,
            far_ratio: np.ndarray | None = None) -> dict:
    """The extremals of x0 (B, 12) as a dict of NumPy arrays (the fields of `Extremals`): the
    fast path where `fast`, then the full pipeline on the rows it failed and (per the check)
    those outside S0, the cheaper verified extremal kept (all rows by the full pipeline
    otherwise)."""
    if not fast:
        return run_chunks(stages.full, x0, stages.fallback_rows, execution.workers)
    e = fast_path(stages, x0, execution, check, tf_pred, far_ratio)
    bad = np.isin(e["status"], BAD_INPUT)
    redo = (e["status"] != Status.SUCCESS) & ~bad
    if check is not None and check.outside:
        redo |= ~bad & ~np.asarray(in_initial_set(np.nan_to_num(x0)))
    redo = np.flatnonzero(redo)
    if redo.size:
        slow = run_chunks(stages.full, x0[redo], stages.fallback_rows, execution.workers)
        keep_cheaper(e, redo, slow)
    return e
