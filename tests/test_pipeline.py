"""The whole pipeline, `landing_jax.solve`, and the command line, on one small batch.

One batch mixes a reference state and a state whose cheapest extremal only a yaw-wrapped
homotopy reaches with a NaN row and a singular-attitude row (and one more state needs the
candidates in turned Earth axes): the bad rows fail alone with their
reason, the good rows are solved, strictly checked, and at least as cheap as independent
references (the SciPy indirect solutions, a direct method). The CLI test reuses the same
compiled program (same options)."""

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
from landing_jax.cli import main
from landing_jax.pipeline import ExtremalCheck, LandingProblem, WarmStart

#: The full pipeline (the homotopies from the origin) alone: the fast path through the library
#: has its own specification (tests/test_warmstart.py).
#: The full pipeline (no library: the paper's homotopies from the origin) on the shipped
#: problem with 20 returned samples per path; tests/test_warmstart.py and the notebooks use it too.
PROBLEM = LandingProblem(n_times=20)
OPTIONS = dict(problem=PROBLEM, library=None)
REFERENCE_ROW = 3  # moderate altitude, t_f* about 14 s
#: A state of S0 (sample 24 of `sample_initial_states(jax.random.key(2024), 1000)`) with psi0
#: near -pi. Marching straight to it reaches the extremal that turns +3.32 rad in yaw (cost
#: 24.43157); marching to the same state wrapped to psi0 + 2 pi reaches the one turning -3.37 rad
#: (cost 24.35247), which is also the cheapest of 7 direct-method solves (CasADi + IPOPT,
#: N = 100, `experiments/compare_direct.py`): both costs are independent direct-method values.
YAW_STATE = np.array([-9.662066822853745, 0.9139119327967204, 39.9328360685058,
                      -0.02296307124113728, 0.24342949672537095, -0.14973291509782438,
                      0.16938040589016246, 0.25725707854903845, -2.834457984598066, 0.0, 0.0, 0.0])
YAW_DIRECT_COST, YAW_STRAIGHT_COST = 24.352472, 24.431568
#: State 23 of results/direct/compare.csv (psi0 = -2.98): the straight and yaw-wrapped marches
#: reach extremals turning -6.14 rad (cost 35.086913, both t_f); the cheapest of the direct
#: method's solves turns +6.18 rad (cost 35.073472), and only the candidate marched in Earth
#: axes turned to an initial yaw of -pi/2 reaches it.
TURNED_STATE = np.array([-9.637839077981063, -2.3366625540032704, 88.94265418278775,
                         -0.2323210883195863, 0.40378484543031967, 0.29061565362198616,
                         -0.2387209990774406, 0.22164044608940348, -2.975499471650607, 0.0, 0.0, 0.0])
TURNED_DIRECT_COST, TURNED_STRAIGHT_COST = 35.073472, 35.086913


@pytest.fixture(scope="module")
def batch(reference):
    x0 = np.zeros((4, 12))
    x0[0] = reference["x0"][REFERENCE_ROW]
    x0[1] = YAW_STATE
    x0[2] = reference["x0"][0]
    x0[2, 4] = np.nan
    x0[3] = reference["x0"][1]
    x0[3, 7] = 1.55  # pitch near pi/2: the Euler kinematics is singular
    return x0


@pytest.fixture(scope="module")
def solution(batch):
    return landing_jax.solve(batch, **OPTIONS)


def test_bad_rows_fail_alone_with_a_readable_reason(solution):
    status = [Status(int(s)) for s in np.asarray(solution.status)]
    assert status[2] == Status.INVALID_INPUT
    assert status[3] == Status.SINGULAR_ATTITUDE
    assert not np.asarray(solution.success)[2:].any()
    assert "non-finite" in solution.reasons[2] and "pi/2" in solution.reasons[3]
    # A failed path is never returned as a solution.
    assert np.all(np.isnan(np.asarray(solution.x)[2:]))
    assert np.all(np.isnan(np.asarray(solution.tf)[2:]))


def test_states_outside_the_initial_set_are_flagged(solution):
    # Rows 0 and 1 are reference states from S0; row 3 has |theta| = 1.55 > pi/4, row 2 is NaN.
    assert np.asarray(solution.in_initial_set).tolist() == [True, True, False, False]


def test_good_rows_are_solved_and_no_costlier_than_the_references(solution, reference):
    success = np.asarray(solution.success)
    assert success[:2].all(), solution.reasons[:2]
    cost, tf = float(solution.cost[0]), float(solution.tf[0])
    ref_cost, ref_tf = reference["cost"][REFERENCE_ROW], reference["tf"][REFERENCE_ROW]
    assert cost <= ref_cost * (1 + 2e-3), (cost, ref_cost)
    if abs(cost - ref_cost) < 2e-3 * ref_cost:  # the reference's extremal: t_f agrees too
        np.testing.assert_allclose(tf, ref_tf, rtol=5e-3)


def test_a_yaw_wrapped_homotopy_reaches_the_cheaper_yaw_branch(solution):
    assert bool(solution.success[1]), solution.reasons[1]
    # Candidates: t_f = 24, the t_f network's, their yaw-wrapped copies, then the two in turned
    # Earth axes; the straight marches (0, 1) reach the costlier branch.
    assert int(solution.candidate[1]) not in (0, 1)
    cost = float(solution.cost[1])
    assert cost <= YAW_DIRECT_COST * (1 + 1e-5) and cost < YAW_STRAIGHT_COST * (1 - 2e-3)
    x = np.asarray(solution.x[1])
    np.testing.assert_allclose(x[0], YAW_STATE, atol=1e-9)  # shifted back to the given psi0
    assert -3.5 < x[-1, 8] - x[0, 8] < -3.2  # the branch turning -3.37 rad


def test_a_homotopy_in_turned_earth_axes_reaches_a_yaw_branch_the_others_miss():
    # One state is padded to the batch of 4 rows above: the same compiled program.
    sol = landing_jax.solve(TURNED_STATE, **OPTIONS)
    assert bool(sol.success[0]), sol.reasons[0]
    assert int(sol.candidate[0]) in (4, 5)
    cost = float(sol.cost[0])
    assert cost <= TURNED_DIRECT_COST * (1 + 1e-5) and cost < TURNED_STRAIGHT_COST * (1 - 2e-4)
    x = np.asarray(sol.x[0])
    np.testing.assert_allclose(x[0], TURNED_STATE, atol=1e-9)  # turned back to the given axes
    np.testing.assert_allclose(x[-1, :2], 0.0, atol=1e-6)
    assert 6.0 < x[-1, 8] - x[0, 8] < 6.4  # the branch turning +6.18 rad


def test_returned_paths_satisfy_the_boundary_conditions_and_value_identities(solution, batch):
    ok = np.asarray(solution.success)
    x, lam = np.asarray(solution.x)[ok], np.asarray(solution.lam)[ok]
    t, ctg = np.asarray(solution.t)[ok], np.asarray(solution.cost_to_go)[ok]
    assert x.shape == (ok.sum(), PROBLEM.n_times, 12) and np.asarray(solution.u).shape[-1] == 4
    np.testing.assert_allclose(x[:, 0], batch[ok], atol=1e-9)
    terminal = x[:, -1][:, [0, 1, 2, 3, 4, 5, 6, 7, 9, 10, 11]]
    np.testing.assert_allclose(terminal, 0.0, atol=1e-6)
    np.testing.assert_allclose(lam[:, -1, 8], 0.0, atol=1e-6)  # lambda_psi(t_f) = 0
    np.testing.assert_allclose(t[:, -1], np.asarray(solution.tf)[ok], rtol=1e-12)
    np.testing.assert_allclose(ctg[:, 0], np.asarray(solution.cost)[ok], rtol=1e-10)
    np.testing.assert_allclose(ctg[:, -1], 0.0, atol=1e-12)
    assert np.all(np.diff(ctg, axis=1) < 0)  # the running cost is >= 1
    thrust = np.asarray(solution.thrust)[ok]
    np.testing.assert_allclose(thrust.sum(-1), np.asarray(solution.u)[ok][..., 0], rtol=1e-10)


def test_every_batch_size_runs_through_the_same_compiled_programs(batch, solution):
    import dataclasses

    # The cascade pads and splits any batch into the programs' fixed rows, so a process
    # compiles each stage once whatever its batch sizes (docs/results.md, "Compilation").
    from landing_jax.pipeline import default_execution, default_warm_start
    from landing_jax.pipeline._programs import _PROGRAMS
    from landing_jax.pipeline._solve import Stages
    from landing_jax.pipeline._stages import LandingPipeline

    before = set(_PROGRAMS)
    for rows in (1, 3):  # the module's batch has 4
        one = landing_jax.solve(batch[:rows], **OPTIONS)
        np.testing.assert_array_equal(one.status, np.asarray(solution.status)[:rows])
    assert set(_PROGRAMS) == before
    # Only `conclude` depends on the returned samples, and no program on the cheapest-extremal
    # check (the host's cascade reads it): one compiled program serves every value of them.
    execution = default_execution()
    pipeline = LandingPipeline(PROBLEM, default_warm_start(), execution.linear_solver, execution.compaction)
    stages = Stages(pipeline, execution, jnp.float64)
    other = Stages(eqx.tree_at(lambda p: p.problem, pipeline, LandingProblem(n_times=7)), execution, jnp.float64)
    assert set(stages.programs) == {"screen", "front", "refine", "assess", "conclude", "full"}
    assert {k for k in stages.programs if stages.programs[k] is not other.programs[k]} == {"conclude"}
    checked = eqx.tree_at(lambda p: p.warm.check, pipeline, ExtremalCheck(turn=0.5, tf_margin=None))
    assert all(p is stages.programs[k] for k, p in Stages(checked, execution, jnp.float64).programs.items())
    # Nor does `conclude` read the warm start or the homotopies: the full pipeline shares it.
    full = Stages(dataclasses.replace(pipeline, warm=WarmStart(library=None)), execution, jnp.float64)
    assert full.programs["conclude"] is stages.programs["conclude"]


def test_a_single_state_gives_a_batch_of_one_and_bad_shapes_raise():
    with pytest.raises(ValueError, match=r"\(12,\) or \(B, 12\)"):
        landing_jax.solve(np.zeros((3, 11)))
    with pytest.raises(ValueError):
        landing_jax.solve(np.zeros((0, 12)))


def test_cli_solve_writes_the_documented_arrays_in_input_order(tmp_path, batch, solution):
    np.save(tmp_path / "in.npy", batch)
    out = tmp_path / "out.npz"
    rc = main(["solve", "--x0", str(tmp_path / "in.npy"), "--out", str(out),
               "--n-steps", "30", "--n-nodes", "81", "--n-times", "20", "--library", "none",
               "--no-progress"])
    assert rc == 0
    with np.load(out) as f:
        np.testing.assert_array_equal(f["x0"], batch)
        np.testing.assert_array_equal(f["success"], np.asarray(solution.success))
        np.testing.assert_array_equal(f["status"], np.asarray(solution.status))
        assert f["t"].shape == (4, 20) and f["x"].shape == (4, 20, 12)
        assert f["lam"].shape == (4, 20, 12) and f["u"].shape == (4, 20, 4)
        assert str(f["reason"][2]).startswith("INVALID_INPUT")


@pytest.mark.parametrize(
    "content, reason",
    [(b"not a numpy file", "cannot read"), (np.zeros((5, 7)), "expected (B, 12)"),
     (np.full((2, 12), "a"), "expected floating point"), (b"", "cannot read")],
    ids=["not-numpy", "wrong-shape", "wrong-dtype", "empty-file"],
)
def test_cli_refuses_unusable_input_with_one_line_and_nonzero_exit(tmp_path, capsys, content, reason):
    path = tmp_path / "in.npy"
    if isinstance(content, np.ndarray):
        np.save(path, content)
    else:
        path.write_bytes(content)
    rc = main(["solve", "--x0", str(path), "--out", str(tmp_path / "o.npz"), "--no-progress"])
    assert rc != 0
    err = capsys.readouterr().err.strip()
    assert reason in err and len(err.splitlines()) == 1
    assert not (tmp_path / "o.npz").exists()


def test_independent_verification_passes_the_solutions_and_catches_a_perturbed_one(solution):
    """diffrax re-integration segment by segment: defects below 1e-4, landing error below 1e-6,
    cost gap below 1e-4 on every success; a 1e-3 kick to the costate mid-path is caught."""
    check = landing_jax.verify(solution)
    ok = np.asarray(solution.success)
    assert np.asarray(check.passed)[ok].all()
    assert not np.asarray(check.passed)[~ok].any()
    assert np.all(np.asarray(check.defect)[ok] < 1e-4)
    assert np.all(np.asarray(check.landing_error)[ok] < 1e-6)
    assert np.all(np.asarray(check.cost_rel_gap)[ok] < 1e-4)
    kicked = np.array(solution.lam)
    kicked[:, 10, 5] += 1e-3 * np.maximum(1.0, np.abs(kicked[:, 10, 5]))
    bad = landing_jax.verify(eqx.tree_at(lambda s: s.lam, solution, jnp.asarray(kicked)))
    assert not np.asarray(bad.passed)[ok].any()
    assert np.all(np.asarray(bad.costate_defect)[ok] > 1e-4)


def test_jax_grad_of_the_total_cost_gives_the_initial_costates(batch, solution):
    # As a user would write it: implicit differentiation at the converged extremals, so the
    # gradient of each path's optimal cost is its lambda(0) (PMP); bad rows get zero gradient.
    total = lambda x0: jnp.nansum(landing_jax.solve(x0, **OPTIONS).cost)
    grad = np.asarray(jax.grad(total)(jnp.asarray(batch)))
    ok = np.asarray(solution.success)
    lam0 = np.asarray(solution.lam)[ok, 0]
    np.testing.assert_allclose(grad[ok], lam0, atol=1e-3 * np.abs(lam0).max())
    assert np.all(grad[~ok] == 0.0)


def test_concurrent_sub_batches_equal_the_one_program_solve(batch, solution):
    # The full pipeline's programs of 2 rows, three at once in host threads on one device (the
    # padding rows are NaN): rows are independent problems, so each gets the one-program answer.
    import dataclasses

    from landing_jax.pipeline import default_execution

    execution = dataclasses.replace(default_execution(), fallback_rows=2, workers=3)
    parts = landing_jax.solve(batch, execution=execution, **OPTIONS)
    np.testing.assert_array_equal(parts.success, np.asarray(solution.success))
    np.testing.assert_array_equal(parts.status, np.asarray(solution.status))
    for key in ("tf", "cost", "x", "lam"):
        np.testing.assert_allclose(getattr(parts, key), getattr(solution, key), rtol=1e-9, atol=1e-9,
                                   equal_nan=True)


SHARDED_SCRIPT = """
import sys, numpy as np, jax
jax.config.update("jax_enable_x64", True)
import landing_jax
assert len(jax.devices()) == 2, jax.devices()
from landing_jax.pipeline import ExtremalCheck, LandingProblem, WarmStart
sol = landing_jax.solve_sharded(np.load(sys.argv[1]), problem=LandingProblem(n_times=int(sys.argv[3])), library=None)
np.savez(sys.argv[2], **{k: np.asarray(getattr(sol, k)) for k in ("success", "status", "tf", "cost", "x", "lam")})
"""


def test_batch_sharded_over_two_devices_equals_the_single_device_solve(batch, solution, tmp_path):
    # Two host CPU devices stand in for GPUs; XLA_FLAGS must be set before JAX starts, hence
    # a fresh process. Each device solves its half of the batch.
    np.save(tmp_path / "x0.npy", batch)
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    subprocess.run([sys.executable, "-c", SHARDED_SCRIPT, str(tmp_path / "x0.npy"),
                    str(tmp_path / "out.npz"), str(PROBLEM.n_times)], env=env, check=True, timeout=1200)
    sharded = np.load(tmp_path / "out.npz")
    np.testing.assert_array_equal(sharded["success"], np.asarray(solution.success))
    np.testing.assert_array_equal(sharded["status"], np.asarray(solution.status))
    for key in ("tf", "cost", "x", "lam"):
        np.testing.assert_allclose(sharded[key], np.asarray(getattr(solution, key)), rtol=1e-9,
                                   atol=1e-9, equal_nan=True)


@pytest.mark.slow
def test_gradient_in_the_mass_matches_central_differences_of_the_pipeline(batch):
    # `-m slow`: three compiled programs. Through the whole pipeline: the model is a field of
    # the pipeline, and a gradient with respect to its mass goes through the same implicit
    # differentiation as x0's. Differences of re-solved pipelines, with the default Newton
    # tolerance, agree to about 1e-3.
    import dataclasses

    from landing_jax.models import Quadrotor

    x0 = jnp.asarray(batch[:2])
    problem = lambda m: dataclasses.replace(PROBLEM, model=Quadrotor(mass=m))
    cost = lambda m: landing_jax.solve(x0, problem(m), library=None).cost.sum()
    grad = float(jax.grad(cost)(jnp.asarray(2.0)))
    step = 1e-3
    fd = float(cost(jnp.asarray(2.0 + step)) - cost(jnp.asarray(2.0 - step))) / (2 * step)
    np.testing.assert_allclose(grad, fd, rtol=1e-3)
