"""The fast path: a library of solved landings, warm starts drawn from it, and the cascade.

A library landing turned about the vertical is an extremal from its turned initial state; the
neighbour lookup does not see yaw; a corrupt library file is refused with a clear error; and
`landing_jax.solve` solves from the library first and re-solves with the full pipeline
exactly the rows the fast path fails, so that reliability cannot fall."""

import dataclasses
import os
import subprocess
import sys

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import landing_jax
from landing_jax import Status
from landing_jax.bvp import residual
from landing_jax.continuation import WarmMarch
from landing_jax.models import Quadrotor, sample_initial_states
from landing_jax.ocp import LandingArgs, PontryaginBVP
from landing_jax.pipeline import ExtremalCheck, LandingProblem, WarmStart
from landing_jax.warmstart import default_library, load_library, save_library

#: The problem of tests/test_pipeline.py, so that the fallback reuses its programs.
PROBLEM = LandingProblem(n_times=20)
OPTIONS = dict(problem=PROBLEM)


@pytest.fixture(scope="module")
def library():
    return default_library()


def test_the_shipped_library_holds_canonical_landings(library):
    assert library.size >= 100
    np.testing.assert_array_equal(np.asarray(library.x0[:, 8]), 0.0)  # initial yaw 0
    assert np.all(np.asarray(library.tf) > 0) and np.all(np.isfinite(np.asarray(library.y)))


def test_a_turned_library_landing_is_an_extremal_from_its_turned_initial_state(library):
    model = Quadrotor()
    bvp = PontryaginBVP(model, free_time=True, free_time_condition="scaled_hamiltonian")
    index = jnp.array([0, 7, 42])
    x0 = jnp.asarray(library.x0[index], jnp.float64).at[:, 8].set(jnp.array([1.2, -3.0, 2.5]))
    tau = jnp.asarray(library.tau, jnp.float64)
    x_start, y, tf = library.warm_starts(model, bvp.pmp, x0, index, tau)
    np.testing.assert_allclose(np.asarray(x_start[:, 8]), np.asarray(x0[:, 8]), atol=1e-6)
    for b in range(3):
        res = residual(bvp, tau, y[b], tf[b:b + 1], LandingArgs(x_start[b], tf[b]))
        # On the stored 41-node mesh the collocation defect is at the discretisation level of
        # that mesh (h^4 of an 81-node solution resampled), and the terminal conditions hold
        # to the float32 storage.
        h = float(tau[1] - tau[0])
        rel = np.max(1.5 * np.abs(np.asarray(res.interior)) / (h * (1 + np.abs(np.asarray(res.f_mid)))))
        assert rel < 5e-2, rel
        assert np.max(np.abs(np.asarray(res.bc_right))) < 1e-3
        assert np.max(np.abs(np.asarray(res.bc_left))) == 0.0


def test_the_nearest_landings_do_not_depend_on_yaw_or_the_turn_of_the_axes(library):
    model = Quadrotor()
    x0 = sample_initial_states(jax.random.key(99), 16)
    turned, _ = model.rotated_about_vertical(x0, jnp.zeros_like(x0), jnp.linspace(-3.0, 3.0, 16))
    np.testing.assert_array_equal(np.asarray(library.nearest(model, x0, 3)),
                                  np.asarray(library.nearest(model, turned, 3)))


def test_nearest_by_turn_alternates_the_two_yaw_turn_directions(library):
    model = Quadrotor()
    x0 = sample_initial_states(jax.random.key(98), 8)
    index = np.asarray(library.nearest(model, x0, 4, by_turn=True))
    turn = np.asarray(library.yaw_turn)[index]
    assert (turn[:, 0::2] >= 0).all() and (turn[:, 1::2] < 0).all()
    # Nearest first within each direction: the first of each is the nearest of its kind.
    nearest = np.asarray(library.nearest(model, x0, library.size))
    for b in range(8):
        first_left = nearest[b][np.asarray(library.yaw_turn)[nearest[b]] >= 0][:2]
        np.testing.assert_array_equal(index[b, 0::2], first_left)
    with pytest.raises(ValueError, match="even"):
        library.nearest(model, x0, 3, by_turn=True)


def test_nearest_with_a_turn_takes_only_the_landings_that_turn_that_way(library):
    model = Quadrotor()
    x0 = sample_initial_states(jax.random.key(96), 6)
    turn = jnp.array([1, -1, 0, 1, -1, 0])
    index = np.asarray(library.nearest(model, x0, 3, turn=turn))
    yaw_turn = np.asarray(library.yaw_turn)
    nearest = np.asarray(library.nearest(model, x0, library.size))
    for b, way in enumerate(np.asarray(turn)):
        kind = nearest[b] if way == 0 else nearest[b][(yaw_turn[nearest[b]] >= 0) == (way > 0)]
        np.testing.assert_array_equal(index[b], kind[:3])


def test_a_warm_start_that_cannot_alternate_turn_directions_is_refused():
    with pytest.raises(ValueError, match="must be even"):
        WarmStart(neighbours=1, attempts=3, by_turn=True)
    WarmStart(neighbours=1, attempts=3, by_turn=False)


def _extremals(status, cost, turn, tf):
    """The cascade's per-row extremal fields (as a dict of NumPy arrays) that its checks read."""
    return {"status": np.asarray(status, np.int32), "cost": np.asarray(cost, float),
            "turn": np.asarray(turn, float), "p": np.asarray(tf, float)[:, None],
            "y": np.zeros((len(status), 2, 24)), "candidate": np.arange(len(status), dtype=np.int32)}


def classes(check, e, tf_pred, far_ratio=None) -> dict:
    """`extra_solves` as {turn class: rows}."""
    from landing_jax.pipeline._cascade import extra_solves

    return {c: r.tolist() for r, c in extra_solves(check, e, tf_pred, far_ratio)}


def test_the_cheapest_extremal_check_solves_again_from_the_yaw_turn_classes_not_yet_tried():
    from landing_jax.warmstart import TurnClass

    s, fail, bad = Status.SUCCESS, Status.CONTINUATION_FAILED, Status.INVALID_INPUT
    # Rows: a small turn on time; far left; far right; a small turn 0.3 s later than predicted;
    # failed; bad input.
    e = _extremals([s, s, s, s, fail, bad], [1.0] * 4 + [np.nan] * 2, [0.3, 2.5, -3.0, 0.4, np.nan, np.nan],
                   [10.0, 10.0, 10.0, 10.3, np.nan, np.nan])
    tf_pred = np.full(6, 10.0)
    got = classes(ExtremalCheck(turn=2.0, tf_margin=0.15, mirror=None), e, tf_pred)
    assert got == {TurnClass.SMALL: [4], TurnClass.LEFT_FAR: [2, 3, 4], TurnClass.RIGHT_FAR: [1, 3, 4]}
    # Without the t_f margin the late row is kept as it is; with a larger turn none is far.
    got = classes(ExtremalCheck(turn=2.0, tf_margin=None, mirror=None), e, tf_pred)
    assert got == {TurnClass.SMALL: [4], TurnClass.LEFT_FAR: [2, 4], TurnClass.RIGHT_FAR: [1, 4]}
    got = classes(ExtremalCheck(turn=3.5, tf_margin=None, mirror=None), e, tf_pred)
    assert got == {c: [4] for c in (TurnClass.SMALL, TurnClass.LEFT_FAR, TurnClass.RIGHT_FAR)}


def test_rows_turning_between_the_mirror_and_far_turns_are_solved_again_from_the_other_way():
    from landing_jax.warmstart import TurnClass

    s = Status.SUCCESS
    # Rows, all on time: turns of 1.5 left and 1.6 right (mirror branches, both in the small
    # class), 0.8 (below the mirror turn), and 2.5 (far: the far rule's, not the mirror's).
    e = _extremals([s] * 4, [1.0] * 4, [1.5, -1.6, 0.8, 2.5], [10.0] * 4)
    tf_pred = np.full(4, 10.0)
    got = classes(ExtremalCheck(turn=2.0, tf_margin=0.0, mirror=1.0, opposite=False), e, tf_pred)
    # From the nearest landings turning the other way, and from those turning far that way.
    assert got == {TurnClass.RIGHT: [0], TurnClass.LEFT: [1], TurnClass.RIGHT_FAR: [0, 3], TurnClass.LEFT_FAR: [1]}
    got = classes(ExtremalCheck(turn=2.0, tf_margin=0.0, mirror=None), e, tf_pred)
    assert got == {TurnClass.RIGHT_FAR: [3]}


def test_small_turns_are_solved_again_from_the_other_way_where_asked():
    from landing_jax.warmstart import TurnClass

    s = Status.SUCCESS
    # Rows, not near far-turning landings: small turns of 0.25 left and 0.4 right on time,
    # one of 1.5 left (the mirror rule's), and a small turn 0.3 s late (the t_f rule's).
    e = _extremals([s] * 4, [1.0] * 4, [0.25, -0.4, 1.5, 0.3], [10.0, 10.0, 10.0, 10.3])
    tf_pred, ratio = np.full(4, 10.0), np.full(4, 2.0)
    got = classes(ExtremalCheck(opposite=True), e, tf_pred, ratio)
    assert got == {TurnClass.RIGHT: [0, 2], TurnClass.LEFT: [1], TurnClass.RIGHT_FAR: [2, 3],
                   TurnClass.LEFT_FAR: [3]}
    assert classes(ExtremalCheck(opposite=False), e, tf_pred, ratio) == {
        TurnClass.RIGHT: [2], TurnClass.RIGHT_FAR: [2, 3], TurnClass.LEFT_FAR: [3]}


def test_small_turns_near_far_turning_landings_are_solved_again_from_both_far_classes():
    from landing_jax.warmstart import TurnClass

    s = Status.SUCCESS
    # Rows, all on time: small turns whose nearest far-turning landing is as near as (ratio
    # 1.0), or much farther than (2.0), the nearest small-turning one; a turn of 1.5 (the
    # mirror rule's) with ratio 1.0; a failed row with ratio 1.0 (solved from every class).
    e = _extremals([s, s, s, Status.CONTINUATION_FAILED], [1.0] * 3 + [np.nan], [0.1, -0.2, 1.5, np.nan],
                   [10.0] * 3 + [np.nan])
    tf_pred, ratio = np.full(4, 10.0), np.array([1.0, 2.0, 1.0, 1.0])
    got = classes(ExtremalCheck(turn=2.0, tf_margin=0.0, mirror=1.0, near=1.15, opposite=False), e, tf_pred, ratio)
    assert got == {TurnClass.SMALL: [3], TurnClass.LEFT_FAR: [0, 3], TurnClass.RIGHT_FAR: [0, 2, 3],
                   TurnClass.RIGHT: [2]}
    # Without the rule, or without the ratios, only the mirror rule and the failed row remain.
    for check, r in ((ExtremalCheck(near=None, opposite=False), ratio), (ExtremalCheck(opposite=False), None)):
        got = classes(check, e, tf_pred, r)
        assert got == {TurnClass.SMALL: [3], TurnClass.LEFT_FAR: [3], TurnClass.RIGHT_FAR: [2, 3],
                       TurnClass.RIGHT: [2]}


def test_the_far_ratio_compares_the_nearest_far_and_small_turning_landings(library):
    from landing_jax.warmstart import FAR_TURN

    model = Quadrotor()
    turn = np.asarray(library.yaw_turn)
    far, small = int(np.flatnonzero(np.abs(turn) > FAR_TURN)[0]), int(np.flatnonzero(np.abs(turn) <= FAR_TURN)[0])
    # A library landing's own initial state (canonical: yaw 0) is at distance 0 from it.
    x0 = jnp.asarray(library.x0[np.array([far, small])], jnp.float64)
    ratio = np.asarray(library.far_ratio(model, x0))
    assert ratio[0] == 0.0 and ratio[1] == np.inf


def test_extremals_the_extra_solves_found_get_the_turn_rules_in_a_second_round():
    from landing_jax.pipeline._cascade import second_round
    from landing_jax.warmstart import TurnClass

    s = Status.SUCCESS
    # After the first round, rows 0-2 hold extremals found by extra solves: row 0 turns far
    # left, and its solve from the landings turning far right failed; row 1 turns far right,
    # and was not solved from those turning far left; row 2 turns 1.5 left, and both of its
    # mirror rule's solves succeeded. Row 3 turns far left too, but kept its first extremal.
    e = _extremals([s] * 4, [1.0] * 4, [4.75, -2.5, 1.5, 3.0], [10.0] * 4)
    tried = {(0, TurnClass.RIGHT_FAR): False, (2, TurnClass.RIGHT): True, (2, TurnClass.RIGHT_FAR): True}
    check = ExtremalCheck(trials=16, retry=64)
    rows, turn, budget = second_round(check, e, np.array([0, 1, 2]), tried)
    got = sorted(zip(rows.tolist(), turn.tolist(), budget.tolist()))
    assert got == [(0, TurnClass.RIGHT_FAR, 64), (1, TurnClass.LEFT_FAR, 16)]
    assert second_round(ExtremalCheck(retry=None), e, np.array([0, 1, 2]), tried)[0].size == 0


def test_the_cheaper_verified_of_two_solves_is_kept():
    from landing_jax.pipeline._cascade import keep_cheaper

    s, fail = Status.SUCCESS, Status.CONTINUATION_FAILED
    first = _extremals([s, s, s, fail], [1.0, 2.0, 3.0, np.nan], [3.0] * 3 + [np.nan], [10.0] * 4)
    # Rows 1, 2, 3 solved again: cheaper, failed, and solved where the first failed.
    second = _extremals([s, fail, s], [1.5, np.nan, 4.0], [-3.0, np.nan, -3.0], [9.0] * 3)
    second["candidate"] += 10
    replaced = keep_cheaper(first, np.array([1, 2, 3]), second)
    np.testing.assert_array_equal(replaced, [1, 3])
    np.testing.assert_array_equal(first["cost"], [1.0, 1.5, 3.0, 4.0])
    np.testing.assert_array_equal(first["candidate"], [0, 10, 2, 12])
    np.testing.assert_array_equal(first["status"], [s] * 4)
    np.testing.assert_array_equal(first["turn"], [3.0, -3.0, 3.0, -3.0])



class _MadeUpStages:
    """`Stages` whose `warm` returns made-up extremals by the class it starts from: the first
    solve (any landing) turns +1.5 rad at cost 2; from the landings turning right, -1.6 rad at
    1.5; from those turning left, +1.4 rad at 1.2; the far classes fail."""

    rows, full_budget = 4, 48
    made = {0: (Status.SUCCESS, 2.0, 1.5), -1: (Status.SUCCESS, 1.5, -1.6), 1: (Status.SUCCESS, 1.2, 1.4)}

    def __init__(self):
        self.calls = []

    def warm_rows(self, x0, turn, budget, own, workers):
        from landing_jax.pipeline._cascade import run_chunks

        return run_chunks(self.warm, x0, self.rows, workers, turn, budget, own)

    def warm(self, x0, turn, budget, own=None):
        import types

        self.calls.append((np.asarray(turn).copy(), np.asarray(budget).copy()))
        fail = (Status.CONTINUATION_FAILED, np.nan, np.nan)
        status, cost, yaw = (np.array(v) for v in zip(*[self.made.get(int(c), fail) for c in turn]))
        return types.SimpleNamespace(**_extremals(status, cost, yaw, np.full(len(turn), 10.0)))


def test_the_fast_path_tells_a_recorder_what_each_part_solved():
    import types

    from landing_jax.pipeline._cascade import fast_path
    from landing_jax.warmstart import TurnClass

    x0, execution, tf_pred = np.zeros((2, 12)), types.SimpleNamespace(workers=1), np.full(2, 100.0)
    parts = []
    record = lambda part, e, **v: parts.append((part, e["cost"].copy(), {k: np.asarray(a) for k, a in v.items()
                                                                           if k != "other"}))
    e = fast_path(_MadeUpStages(), x0, execution, ExtremalCheck(), tf_pred, record=record)
    assert [p for p, _, _ in parts] == ["first", "first_round", "second_round"]
    np.testing.assert_array_equal(parts[0][1], [2.0, 2.0])  # the first solve
    first_round = parts[1][2]
    assert sorted(zip(first_round["rows"].tolist(), first_round["turn"].tolist())) == sorted(
        (r, c) for r in (0, 1) for c in (TurnClass.RIGHT, TurnClass.RIGHT_FAR))  # the mirror rule of +1.5
    assert (first_round["budget"] == 16).all()
    np.testing.assert_array_equal(parts[1][1], [1.5, 1.5])  # -1.6 kept
    assert set(parts[2][2]["turn"].tolist()) == {TurnClass.LEFT, TurnClass.LEFT_FAR}  # the rule on -1.6
    np.testing.assert_array_equal(e["cost"], [1.2, 1.2])
    unrecorded = fast_path(_MadeUpStages(), x0, execution, ExtremalCheck(), tf_pred)
    np.testing.assert_array_equal(unrecorded["cost"], e["cost"])

def _two_warm_starts(library):
    """(bvp, x0, tau, x_start, y, tf, solver): two states of S0, each with its nearest library
    landing as a warm start on 41 nodes, and a loose march solver."""
    model = Quadrotor()
    bvp = PontryaginBVP(model, free_time=True, free_time_condition="scaled_hamiltonian")
    x0 = sample_initial_states(jax.random.key(97), 2)
    tau = jnp.linspace(0.0, 1.0, 41)
    index = library.nearest(model, x0, 1)[:, 0]
    x_start, y, tf = library.warm_starts(model, bvp.pmp, x0, index, tau)
    newton = landing_jax.bvp.ChordNewton(max_iterations=8, max_jacobians=3)
    solver = landing_jax.bvp.CollocationSolver(tol=1e-2, newton=newton, max_mesh_refinements=0,
                                               compaction=landing_jax.bvp.Compaction(()))
    return bvp, x0, tau, x_start, y, tf, solver


def test_a_warm_march_that_gives_up_starts_again_from_the_next_start(library):
    # Row b marches from a NaN start first (it cannot converge, so it gives up after its
    # trials) and then from a real neighbour: it must end where a march from that neighbour
    # alone ends.
    bvp, x0, tau, x_start, y, tf, solver = _two_warm_starts(library)
    control = WarmMarch(first_step=0.5, max_trials=4)
    taus = jnp.tile(tau, (2, 1))
    alone = landing_jax.continuation.warm_march(solver, bvp, x_start[:, None], taus, y[:, None],
                                                tf[:, None], x0, control)
    bad = jnp.stack([jnp.full_like(y, jnp.nan), y], axis=1)
    again = landing_jax.continuation.warm_march(solver, bvp, jnp.stack([x_start, x_start], 1), taus,
                                                bad, jnp.stack([tf, tf], 1), x0, control)
    assert np.asarray(alone.reached).all() and np.asarray(again.reached).all()
    assert (np.asarray(again.steps) > np.asarray(alone.steps)).all()
    np.testing.assert_allclose(np.asarray(again.solution.y), np.asarray(alone.solution.y), atol=1e-10)
    np.testing.assert_allclose(np.asarray(again.solution.p), np.asarray(alone.solution.p), atol=1e-10)


def test_a_warm_march_stops_at_its_trial_budget_over_all_starts(library):
    bvp, x0, tau, x_start, y, tf, solver = _two_warm_starts(library)
    # A first step of 1/2 needs at least two trials to reach s = 1.
    march = lambda budget: landing_jax.continuation.warm_march(
        solver, bvp, x_start[:, None], jnp.tile(tau, (2, 1)), y[:, None], tf[:, None], x0,
        WarmMarch(first_step=0.5, max_trials=8), trial_budget=budget)
    free, capped = march(None), march(jnp.array([1, 100]))
    assert np.asarray(free.reached).all() and (np.asarray(free.steps) >= 2).all()
    np.testing.assert_array_equal(np.asarray(capped.reached), [False, True])
    np.testing.assert_array_equal(np.asarray(capped.steps), [1, np.asarray(free.steps)[1]])


def test_a_saved_library_loads_back_equal(library, tmp_path):
    path = save_library(tmp_path / "lib.npz", library)
    again = load_library(path)
    for field in dataclasses.fields(library):
        np.testing.assert_array_equal(np.asarray(getattr(again, field.name)),
                                      np.asarray(getattr(library, field.name)))


def test_a_corrupt_library_file_is_refused_with_a_clear_error(library, tmp_path):
    (tmp_path / "garbage.npz").write_bytes(b"not a library")
    with pytest.raises(ValueError, match="not a readable landing library"):
        load_library(tmp_path / "garbage.npz")
    np.savez(tmp_path / "partial.npz", x0=np.zeros((2, 12)))
    with pytest.raises(ValueError, match="missing"):
        load_library(tmp_path / "partial.npz")
    fields = {f.name: np.asarray(getattr(library, f.name)) for f in dataclasses.fields(library)}
    fields["y"] = fields["y"].copy()
    fields["y"][3, 5, 2] = np.nan
    np.savez(tmp_path / "nan.npz", format_version=1, **fields)
    with pytest.raises(ValueError, match="non-finite"):
        load_library(tmp_path / "nan.npz")
    fields["y"] = fields["y"][:, :, :12]
    fields["y"][...] = 0.0
    np.savez(tmp_path / "shape.npz", format_version=1, **fields)
    with pytest.raises(ValueError, match="shape"):
        load_library(tmp_path / "shape.npz")


@pytest.fixture(scope="module")
def states():
    x0 = np.array(sample_initial_states(jax.random.key(31), 4))
    x0[2] = [14.0, -12.0, 112.0, 0.6, -0.2, 0.3, 0.5, -0.4, 2.0, 0.0, 0.0, 0.0]  # outside S0
    x0[3, 5] = np.nan
    return x0


def test_solve_takes_the_fast_path_and_reports_it(states):
    sol = landing_jax.solve(states, **OPTIONS)
    assert sol.success[:3].all(), sol.reasons
    assert sol.status[3] == Status.INVALID_INPUT and not sol.fast_path[3]
    assert sol.fast_path[:2].all()  # states of S0, among the library's
    assert not bool(sol.in_initial_set[2])
    # The same extremal conditions as any solution: the independent check passes.
    assert np.asarray(landing_jax.verify(sol).passed)[:3].all()


def test_rows_the_fast_path_fails_are_solved_by_the_full_pipeline(states):
    # A warm march allowed one tiny step cannot reach any x0, so every row must come from the
    # fallback, equal to the full pipeline's own solve.
    never = WarmMarch(first_step=1e-3, max_trials=1)
    sol = landing_jax.solve(states, PROBLEM, WarmStart(march=never))
    full = landing_jax.solve(states, PROBLEM, library=None)
    assert not np.asarray(sol.fast_path).any()
    np.testing.assert_array_equal(np.asarray(sol.status), np.asarray(full.status))
    np.testing.assert_allclose(np.asarray(sol.cost), np.asarray(full.cost), rtol=1e-12)
    assert sol.success[:3].all()


SHARDED_SCRIPT = """
import sys, numpy as np, jax
jax.config.update("jax_enable_x64", True)
import landing_jax
assert len(jax.devices()) == 2, jax.devices()
from landing_jax.pipeline import LandingProblem
sol = landing_jax.solve(np.load(sys.argv[1]), LandingProblem(n_times=int(sys.argv[3])))
np.savez(sys.argv[2], **{k: np.asarray(getattr(sol, k)) for k in ("success", "status", "cost", "x", "fast_path")})
"""


def test_the_cascade_sharded_over_two_devices_equals_the_single_device_solve(states, tmp_path):
    # `solve` splits each stage over the local devices when there are several (the CLI makes
    # two host devices on a multi-core machine); XLA_FLAGS must be set before JAX starts.
    np.save(tmp_path / "x0.npy", states)
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    subprocess.run([sys.executable, "-c", SHARDED_SCRIPT, str(tmp_path / "x0.npy"),
                    str(tmp_path / "out.npz"), str(PROBLEM.n_times)], env=env, check=True, timeout=1500)
    sharded = np.load(tmp_path / "out.npz")
    single = landing_jax.solve(states, **OPTIONS)
    for key in ("success", "status", "fast_path"):
        np.testing.assert_array_equal(sharded[key], np.asarray(getattr(single, key)))
    for key in ("cost", "x"):
        np.testing.assert_allclose(sharded[key], np.asarray(getattr(single, key)), rtol=1e-9,
                                   atol=1e-9, equal_nan=True)


def test_the_finer_solve_stage_changes_only_the_rows_that_need_it(states):
    # The fast path runs `refine` only for a batch with a row above tol; elsewhere
    # `pad_candidates` stands in for it, which is exact only if `refine` leaves every other
    # row as `pad_candidates` does. `solve`'s own programs (of `execution.rows` rows).
    from landing_jax.pipeline import default_execution, default_warm_start
    from landing_jax.pipeline._solve import Stages, _pad_candidates_np
    from landing_jax.pipeline._stages import LandingPipeline

    execution = default_execution()
    pipeline = LandingPipeline(PROBLEM, default_warm_start(), execution.linear_solver, execution.compaction)
    stages = Stages(pipeline, execution, jnp.float64)
    rows, n = execution.rows, PROBLEM.n_nodes
    x0 = np.concatenate([states, np.full((rows - len(states), 12), np.nan)])
    front = stages.front(x0, np.zeros(rows, np.int32), np.full(rows, stages.full_budget, np.int32))
    assert front.tau.shape[1] == n
    # Row 0 as if its error estimate were above tol: the finer solve re-solves it.
    front = dataclasses.replace(front, status=front.status.at[0].set(Status.TOLERANCE_NOT_MET))
    refined, padded = stages.programs["refine"](stages.search, front), _pad_candidates_np(front)
    assert refined.tau.shape == padded.tau.shape == (rows, 2 * n - 1)
    need = np.asarray(front.status) == Status.TOLERANCE_NOT_MET
    for a, b in zip(jax.tree.leaves(refined), jax.tree.leaves(padded)):
        np.testing.assert_array_equal(np.asarray(a)[~need], np.asarray(b)[~need])
    assert refined.status[0] == Status.SUCCESS
    assert np.unique(np.asarray(refined.tau[0])).size == 2 * n - 1


def test_every_row_that_needs_the_finer_solve_gets_it_whatever_its_program_holds(states):
    # `refine` re-solves a share of its rows at a time (`refine_fraction`: 2 of 8 here; the
    # shipped 1.0 solves all of them at once); with more rows in need it goes on with the rest,
    # so that a row's answer does not depend on its batch. Rows 5 and 6 come after five others
    # in need: they are refined in later sub-batches, and exactly as where they are the only
    # rows in need.
    from landing_jax.pipeline import default_execution, default_warm_start
    from landing_jax.pipeline._solve import Stages
    from landing_jax.pipeline._stages import LandingPipeline

    execution = default_execution()
    warm = dataclasses.replace(default_warm_start(), refine_fraction=0.25)
    pipeline = LandingPipeline(PROBLEM, warm, execution.linear_solver, execution.compaction)
    stages = Stages(pipeline, execution, jnp.float64)
    rows = execution.rows
    assert int(round(pipeline.warm.refine_fraction * rows)) < 7
    x0 = np.full((rows, 12), np.nan)
    x0[5:7] = states[:2]
    front = stages.front(x0, np.zeros(rows, np.int32), np.full(rows, stages.full_budget, np.int32))
    assert np.all(np.asarray(front.status)[5:7] == Status.SUCCESS)

    def marked(which):
        status = np.asarray(front.status).copy()
        status[which] = Status.TOLERANCE_NOT_MET
        return dataclasses.replace(front, status=jnp.asarray(status))

    crowded = stages.programs["refine"](stages.search, marked(np.arange(7)))
    alone = stages.programs["refine"](stages.search, marked([5, 6]))
    assert np.all(np.asarray(crowded.status)[5:7] == Status.SUCCESS)
    for a, b in zip(jax.tree.leaves(crowded), jax.tree.leaves(alone)):
        if np.ndim(a) and np.shape(a)[0] == rows:
            np.testing.assert_array_equal(np.asarray(a)[5:7], np.asarray(b)[5:7])


def test_rows_that_need_the_finer_solve_are_gathered_from_every_program_with_the_same_answers(states):
    # `Stages.warm_rows` refines the rows that need it gathered from all of a batch's programs
    # into full ones (`_refine_packed`): each marked row gets the answer its own program's
    # `refine` gives it (to rounding: its solve shares a batch with other rows), every other
    # row is left as `pad_candidates` leaves it, and each program gets its own rows back.
    from landing_jax.pipeline import default_execution, default_warm_start
    from landing_jax.pipeline._solve import Stages, _pad_candidates_np
    from landing_jax.pipeline._stages import LandingPipeline

    execution = default_execution()
    pipeline = LandingPipeline(PROBLEM, default_warm_start(), execution.linear_solver, execution.compaction)
    stages = Stages(pipeline, execution, jnp.float64)
    rows = execution.rows
    cands = []
    for place, mark in ((0, [0]), (3, [3, 4])):  # two programs, the states in other rows
        x0 = np.full((rows, 12), np.nan)
        x0[place : place + 2] = states[:2]
        c = jax.tree.map(np.asarray, stages.front(x0, np.zeros(rows, np.int32),
                                                  np.full(rows, stages.full_budget, np.int32)))
        assert np.all(c.status[place : place + 2] == Status.SUCCESS)
        status = c.status.copy()
        status[mark] = Status.TOLERANCE_NOT_MET
        cands.append((dataclasses.replace(c, status=status), mark))
    packed = stages._refine_packed([c for c, _ in cands], workers=2)
    for (c, mark), got in zip(cands, packed):
        own = stages.programs["refine"](stages.search, c)
        padded = _pad_candidates_np(c)
        others = np.setdiff1d(np.arange(rows), mark)
        assert np.all(np.asarray(got.status)[mark] == Status.SUCCESS)
        for a, b, p in zip(jax.tree.leaves(got), jax.tree.leaves(own), jax.tree.leaves(padded)):
            a, b, p = np.asarray(a), np.asarray(b), np.asarray(p)
            if a.shape[0] != rows:
                continue
            np.testing.assert_allclose(a[mark], b[mark], rtol=1e-10, atol=1e-12)
            np.testing.assert_array_equal(a[others], p[others])
        np.testing.assert_array_equal(np.asarray(got.x0), c.x0)


def test_a_check_march_that_reaches_the_rows_own_extremal_is_not_solved_again(states):
    # The cheapest-extremal check's screen (ExtremalCheck.skip_known): given the (t_f, lambda(0))
    # of the extremal each row has, a march that reaches it again reports KNOWN_EXTREMAL, with
    # no second final solve; a row whose known extremal is another (lambda(0) doubled here) or
    # none (NaN) is solved as without the screen.
    from landing_jax.pipeline import default_execution, default_warm_start
    from landing_jax.pipeline._solve import Stages
    from landing_jax.pipeline._stages import LandingPipeline

    execution = default_execution()
    pipeline = LandingPipeline(PROBLEM, default_warm_start(), execution.linear_solver, execution.compaction)
    stages = Stages(pipeline, execution, jnp.float64)
    rows = execution.rows
    x0 = np.full((rows, 12), np.nan)
    x0[:4] = np.concatenate([states[:2], states[:2]])
    args = (stages.search, x0, np.zeros(rows, np.int32), np.full(rows, stages.full_budget, np.int32))
    first = stages.programs["front"](*args, np.full((rows, 13), np.nan))
    assert np.all(np.asarray(first.status)[:4] == Status.SUCCESS)
    own = np.concatenate([np.asarray(first.p), np.asarray(first.y)[:, 0, 12:]], axis=1)
    own[2, 1:] *= 2.0
    own[3] = np.nan
    again = stages.programs["front"](*args, own)
    np.testing.assert_array_equal(np.asarray(again.status)[:4], [Status.KNOWN_EXTREMAL] * 2 + [Status.SUCCESS] * 2)
    np.testing.assert_allclose(np.asarray(again.y)[2:4], np.asarray(first.y)[2:4], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(np.asarray(again.p)[2:4], np.asarray(first.p)[2:4], rtol=1e-12)


def test_transformations_of_solve_take_the_fast_path_and_give_its_answers(states):
    # jit, vmap and grad run the same cascade on the concrete values (a host callback), so the
    # primal values are those of a plain call, fast path included; the gradient of each row's
    # optimal cost is its lambda(0) (PMP), and bad rows get zero gradient.
    plain = landing_jax.solve(states, **OPTIONS)
    jitted = jax.jit(lambda x: landing_jax.solve(x, **OPTIONS))(jnp.asarray(states))
    for key in ("status", "fast_path"):
        np.testing.assert_array_equal(np.asarray(getattr(jitted, key)), np.asarray(getattr(plain, key)))
    for key in ("cost", "tf", "x", "lam"):
        np.testing.assert_allclose(np.asarray(getattr(jitted, key)), np.asarray(getattr(plain, key)), rtol=1e-12,
                                   atol=1e-12, equal_nan=True)
    mapped = jax.vmap(lambda x: landing_jax.solve(x, **OPTIONS).cost[0])(jnp.asarray(states[:2]))
    np.testing.assert_allclose(np.asarray(mapped), np.asarray(plain.cost)[:2], rtol=1e-12)

    grad = np.asarray(jax.grad(lambda x: jnp.nansum(landing_jax.solve(x, **OPTIONS).cost))(jnp.asarray(states)))
    ok = np.asarray(plain.success)
    assert ok[:3].all() and np.asarray(plain.fast_path)[:2].all()
    lam0 = np.asarray(plain.lam)[ok, 0]
    np.testing.assert_allclose(grad[ok], lam0, rtol=0, atol=1e-5 * np.abs(lam0).max())
    assert np.all(grad[~ok] == 0.0)


#: Two states of S0 from this project's own cheapest-extremal study (rows 801 and 293 of
#: `python experiments/studies/cheapest_extremal.py --n 1000 --seed 2902`; no benchmark or other
#: test draws that seed). The fast path's first solve reaches a costlier branch: on the first,
#: turning +0.13 rad in yaw (cost 34.56491, where the full pipeline lands too), against -6.13 rad
#: (33.28636); on the second -2.49 rad (20.81061) against +1.95 (19.95815, the full pipeline's).
CHECK_STATES = np.array([
    [4.183211302135135, -7.527667027704545, 77.82894770956086, 0.45907412121881297, -0.24001980735280304,
     0.0010463116269265882, 0.06521077897165284, 0.13821663603461964, -1.0411154217529783, 0.0, 0.0, 0.0],
    [4.3119604012362736, 9.672435094785271, 25.37516156693334, 0.2912140859193968, -0.31935821570377865,
     -0.3569641316797656, -0.14339433973779858, -0.08484849167725028, 0.9691473622875231, 0.0, 0.0, 0.0]])


def test_the_cheapest_extremal_check_replaces_a_costlier_first_branch():
    first = landing_jax.solve(CHECK_STATES, PROBLEM, WarmStart(check=None))
    kept = landing_jax.solve(CHECK_STATES, **OPTIONS)
    assert np.asarray(first.success).all() and np.asarray(kept.success).all(), kept.reasons
    assert np.asarray(first.fast_path).all() and np.asarray(kept.fast_path).all()
    np.testing.assert_allclose(np.asarray(first.cost), [34.564912, 20.810611], rtol=1e-5)
    np.testing.assert_allclose(np.asarray(kept.cost), [33.286355, 19.958153], rtol=1e-5)
    x = np.asarray(kept.x)
    turn = x[:, -1, 8] - x[:, 0, 8]
    assert turn[0] < -6.0 and 1.5 < turn[1] < 2.5  # the branches the check found
    assert np.asarray(landing_jax.verify(kept).passed).all()


#: A state outside S0 (row 239 of `python experiments/studies/cheapest_extremal.py --n 256
#: --seed 2903 --set outside`; no benchmark or other test draws that seed): far from the
#: library's landings. The 41-node march's first solve turned -6.97 rad in yaw (cost 23.978), and
#: its check found nothing cheaper; the full pipeline's homotopies from the origin find a branch
#: turning -5.35 rad (22.645). The shipped march's check finds that branch too, on another mesh,
#: so which copy is kept turns on digits: the test asks for the cheaper of the two.
OUTSIDE_STATE = np.array([-19.567187136331043, 15.903638399475298, 36.9926482309479, 0.687460082018728,
                          -0.28466676808070135, -0.6546131595306304, 0.07633779837740828, -0.01935418179658699,
                          1.091207224034024, 0.20758000821347022, 0.03596441429907493, -0.4378879140121301])


def test_outside_s0_the_full_pipeline_competes_and_the_cheaper_extremal_is_kept():
    warm_only = landing_jax.solve(OUTSIDE_STATE, PROBLEM, WarmStart(check=ExtremalCheck(outside=False)))
    kept = landing_jax.solve(OUTSIDE_STATE, **OPTIONS)
    full = landing_jax.solve(OUTSIDE_STATE, **OPTIONS, library=None)
    assert not np.asarray(kept.in_initial_set)[0]
    assert all(bool(np.asarray(s.success)[0]) for s in (warm_only, kept, full)), kept.reasons
    assert np.asarray(warm_only.fast_path)[0]
    # the branch turning -5.35 rad, not the costlier -6.97 rad one
    np.testing.assert_allclose([float(warm_only.cost[0]), float(full.cost[0])], 22.644675, rtol=1e-6)
    fast_is_cheaper = float(warm_only.cost[0]) <= float(full.cost[0])
    assert bool(np.asarray(kept.fast_path)[0]) == fast_is_cheaper  # which path solved it
    np.testing.assert_allclose(np.asarray(kept.cost), np.minimum(warm_only.cost, full.cost), rtol=1e-12)
    assert np.asarray(landing_jax.verify(kept).passed).all()


#: An S0 state (row 658 of `python experiments/studies/cheapest_extremal.py --n 1000 --seed 2905`;
#: no benchmark or other test draws that seed): the fast path's first extremal turns -1.55 rad
#: in yaw (cost 14.9985), on time for the t_f network, and its mirror turns +1.67 rad (14.8417):
#: both are in the small-turn class, so only the mirror rule solves it from the other way.
MIRROR_STATE = np.array([-5.91044941739622, 9.005171888953512, 10.53990717678355, 0.3022743249578135,
                         0.007250558576558097, 0.4529924676349668, -0.0830029374754776, 0.2020900438622607,
                         2.09467759552503, 0.0, 0.0, 0.0])


def test_a_row_turning_one_way_is_solved_from_the_other_way_and_the_cheaper_mirror_kept():
    # (Without the mirror rule the near rule would take this row: with no mirror turn it
    # applies to every turn, and this row's far-turning landings are near.)
    without = landing_jax.solve(MIRROR_STATE, PROBLEM, WarmStart(check=ExtremalCheck(mirror=None, near=None)))
    kept = landing_jax.solve(MIRROR_STATE, **OPTIONS)
    assert np.asarray(without.success)[0] and np.asarray(kept.success)[0], kept.reasons
    turn = lambda sol: float(sol.x[0, -1, 8] - sol.x[0, 0, 8])
    assert -2.0 < turn(without) < -1.0 and 1.0 < turn(kept) < 2.0
    assert float(kept.cost[0]) < float(without.cost[0]) * (1 - 5e-3)
    assert np.asarray(kept.fast_path)[0]  # the warm starts found it, not the full pipeline
    assert np.asarray(landing_jax.verify(kept).passed).all()


#: Two S0 states (row 649 of `python experiments/studies/cheapest_extremal.py --n 1000 --seed
#: 2916`, row 611 of `--seed 2907`; no benchmark or other test draws those seeds), each on time
#: for the t_f network. The first solve of the first turns +1.79 rad in yaw (16.33508); from
#: the landings turning the other way the check finds its mirror, -1.78 rad (16.31206). The
#: second turns +0.21 rad (33.57583), and no rule but the near one asks about it (its
#: far-turning landings are near); from those the check finds -3.78 rad (33.51132).
FAR_STATES = np.array([
    [7.08953774172484, 6.239012826198508, 14.476258869794854, -0.3133790345859129, -0.13040723894882622,
     -0.12713653520494916, 0.002676626933610482, 0.10061068338780987, 0.6062014735720389, 0.0, 0.0, 0.0],
    [-7.165344415142818, 9.110916251958209, 85.1997306796529, 0.32015342453441575, 0.25292379722148484,
     -0.017464382789671662, 0.505197142770111, 0.2706500126864082, -2.6838488370521785, 0.0, 0.0, 0.0]])


def test_rows_are_solved_again_from_far_turning_landings_and_the_cheaper_branch_kept():
    first = landing_jax.solve(FAR_STATES, PROBLEM, WarmStart(check=None))
    without_near = landing_jax.solve(FAR_STATES, PROBLEM, WarmStart(check=ExtremalCheck(near=None)))
    kept = landing_jax.solve(FAR_STATES, **OPTIONS)
    for sol in (first, without_near, kept):
        assert np.asarray(sol.success).all() and np.asarray(sol.fast_path).all(), sol.reasons
    turn = lambda sol: np.asarray(sol.x[:, -1, 8] - sol.x[:, 0, 8])
    assert 1.0 < turn(first)[0] < 2.0 and abs(turn(first)[1]) < 0.5
    assert -2.0 < turn(without_near)[0] < -1.0 and abs(turn(without_near)[1]) < 0.5  # the mirror rule's
    assert -2.0 < turn(kept)[0] < -1.0 and turn(kept)[1] < -2.0  # and the near rule's
    assert np.all(np.asarray(kept.cost) < np.asarray(first.cost) * (1 - 1e-3))
    np.testing.assert_allclose(np.asarray(kept.cost), [16.312062, 33.511315], rtol=1e-5)
    assert np.asarray(landing_jax.verify(kept).passed).all()

def test_a_solve_from_the_extremal_itself_as_guess_returns_that_extremal(states):
    # `LandingPipeline.from_guess` (for learned warm starts): given the solution's own (x,
    # lambda) at the mesh nodes and its t_f, the strict solve returns the same extremal in a
    # few Newton iterations; a row with a non-finite guess fails alone. The guess leaves the
    # solution's adapted mesh for uniform nodes, so the costs agree to the discretisation's
    # level (about 1e-7, as against the direct method), not to rounding.
    from landing_jax.pipeline import LandingPipeline, default_execution, default_warm_start

    problem = LandingProblem(n_times=LandingProblem().n_nodes)  # samples on the mesh's nodes
    sol = landing_jax.solve(states[:2], problem)
    assert sol.success.all()
    y = np.concatenate([np.asarray(sol.x), np.asarray(sol.lam)], axis=-1)
    x0 = np.concatenate([states[:2], states[:1]])
    y = np.concatenate([y, np.full_like(y[:1], np.nan)])
    tf = np.append(np.asarray(sol.tf), 20.0)
    execution = default_execution()
    pipeline = LandingPipeline(problem, default_warm_start(), execution.linear_solver, execution.compaction)

    @eqx.filter_jit
    def from_guess(pipe, x0, y, tf):
        return pipe.conclude(x0, pipe.assess(pipe.refine(pipe.from_guess(x0, y, tf))))

    again = from_guess(pipeline, jnp.asarray(x0), jnp.asarray(y), jnp.asarray(tf))
    assert list(np.asarray(again.success)) == [True, True, False]
    assert again.status[2] == Status.CONTINUATION_FAILED
    np.testing.assert_allclose(again.cost[:2], sol.cost, rtol=1e-6)
    np.testing.assert_allclose(again.tf[:2], sol.tf, rtol=1e-6)
    np.testing.assert_allclose(again.lam[:2, 0], sol.lam[:, 0], rtol=1e-4, atol=1e-4)
    assert np.all(np.asarray(again.iterations[:2]) <= 3)
    with pytest.raises(ValueError, match="expected y"):
        pipeline.from_guess(jnp.asarray(x0), jnp.asarray(y[:, :10]), jnp.asarray(tf))


#: Row 388 of the cheapest-extremal study's seed 2916 (docs/results.md, "The cheapest
#: extremal"): a small turn, +0.25 rad (25.5026), on time for the t_f network and not near
#: far-turning landings (`far_ratio` 1.43), so no rule but `opposite` sees it; from the nearest
#: landings turning the other way the check finds -1.50 rad (25.4976, 0.020% cheaper).
OPPOSITE_STATE = np.array([2.4694609185307073, 0.6832015408633687, 46.43529232381776, 0.21446336893907114,
                           -0.18287789880395078, 0.0566767521748317, 0.2732813592040846, -0.4297624204095307,
                           -1.4229035795786669, 0.0, 0.0, 0.0])


def test_small_turns_on_time_are_solved_again_from_the_other_way_and_the_cheaper_branch_kept():
    without = landing_jax.solve(OPPOSITE_STATE, PROBLEM, WarmStart(check=ExtremalCheck(opposite=False)))
    kept = landing_jax.solve(OPPOSITE_STATE, **OPTIONS)
    for sol in (without, kept):
        assert np.asarray(sol.success).all() and np.asarray(sol.fast_path).all(), sol.reasons
    turn = lambda sol: float(np.asarray(sol.x[0, -1, 8] - sol.x[0, 0, 8]))
    assert 0.0 < turn(without) < 0.5 and -2.0 < turn(kept) < -1.0
    assert float(kept.cost[0]) < float(without.cost[0]) * (1 - 1e-4)
    np.testing.assert_allclose(float(kept.cost[0]), 25.4976, rtol=1e-5)
    assert np.asarray(landing_jax.verify(kept).passed).all()
