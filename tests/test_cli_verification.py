"""`landing_jax.solve_verified` and `python -m landing_jax solve` verify every success
independently; a success that fails the verification is re-solved on a twice finer mesh, and if
it fails again it is saved as a failure (VERIFICATION_FAILED), never as a solution. Fast: the
pipeline's `solve` and `verify` are replaced by fakes: passed as `solve_fn` / `verify_fn` to
`solve_verified`, and for the command line (which passes neither) substituted for the defaults
that `landing_jax.pipeline._verified` looks up at call time, `landing_jax.pipeline._solve.solve`
and `landing_jax.validation.verify`."""

from pathlib import Path

import numpy as np
import pytest

import landing_jax
from landing_jax import Status
from landing_jax.cli import main
from landing_jax.pipeline import default_problem


def fake_solution(x0, n_nodes):
    b, m = x0.shape[0], 5
    t = np.linspace(0.0, 1.0, m)[None].repeat(b, 0)
    return landing_jax.LandingSolution(
        x0=x0, success=np.ones(b, bool), status=np.zeros(b, int), tf=np.full(b, float(n_nodes)),
        cost=np.ones(b), t=t, x=np.zeros((b, m, 12)), lam=np.zeros((b, m, 12)),
        u=np.zeros((b, m, 4)), thrust=np.zeros((b, m, 4)), cost_to_go=np.ones((b, m)),
        in_initial_set=np.ones(b, bool), error=np.zeros(b), iterations=np.full(b, n_nodes),
        homotopy_steps=np.zeros(b, int), candidate=np.zeros(b, int),
    )


@pytest.fixture
def fakes():
    calls = []

    def solve(x0, problem=None, warm_start=None, execution=None):
        n_nodes = (problem or default_problem()).n_nodes
        calls.append((np.asarray(x0).copy(), n_nodes))
        return fake_solution(np.asarray(x0), n_nodes)

    def verify(sol):
        # Row with x = 1 fails on the coarse mesh (tf stands for the mesh size here); with
        # fails_fine it fails on the fine mesh too.
        bad = (np.asarray(sol.x0)[:, 0] == 1.0) & ((np.asarray(sol.tf) < 100) | verify.fails_fine)
        zeros = np.zeros(bad.shape[0])
        return landing_jax.Verification(
            defect=np.where(bad, 1e-3, 1e-6), costate_defect=zeros, landing_error=zeros,
            initial_error=zeros, transversality=zeros, hamiltonian=zeros, cost_rel_gap=zeros,
            passed=~bad)

    verify.fails_fine = False
    return calls, solve, verify


@pytest.fixture
def cli_fakes(fakes, monkeypatch):
    _, solve, verify = fakes
    monkeypatch.setattr(landing_jax.pipeline._solve, "solve", solve)
    monkeypatch.setattr(landing_jax.validation, "verify", verify)
    return fakes


def _run(tmp_path):
    x0 = np.zeros((3, 12))
    x0[1, 0] = 1.0
    np.save(tmp_path / "in.npy", x0)
    assert main(["solve", "--x0", str(tmp_path / "in.npy"), "--out", str(tmp_path / "out.npz"),
                 "--no-progress"]) == 0
    return np.load(tmp_path / "out.npz")


def test_an_unverified_success_is_re_solved_on_a_finer_mesh(cli_fakes, tmp_path):
    calls, _, _ = cli_fakes
    out = _run(tmp_path)
    assert [n for _, n in calls] == [81, 161]
    np.testing.assert_array_equal(calls[1][0][:, 0], [1.0])  # only the unverified row
    assert out["success"].all() and out["verify_passed"].all()
    np.testing.assert_array_equal(out["tf"], [81.0, 161.0, 81.0])  # row 1 from the fine mesh


def test_a_path_failing_verification_twice_is_saved_as_a_failure(cli_fakes, tmp_path):
    _, _, verify = cli_fakes
    verify.fails_fine = True
    out = _run(tmp_path)
    np.testing.assert_array_equal(out["success"], [True, False, True])
    assert out["status"][1] == Status.VERIFICATION_FAILED
    assert "verification" in str(out["reason"][1])
    assert np.isnan(out["tf"][1]) and np.isnan(out["x"][1]).all()
    assert np.isfinite(out["tf"][[0, 2]]).all()


def test_solve_verified_reports_which_rows_were_refined(fakes):
    calls, solve, verify = fakes
    x0 = np.zeros((3, 12))
    x0[1, 0] = 1.0
    result = landing_jax.solve_verified(x0, solve_fn=solve, verify_fn=verify)
    # The batch, then the one unverified row on the twice finer mesh.
    assert [(c.shape[0], n) for c, n in calls] == [(3, 81), (1, 161)]
    np.testing.assert_array_equal(result.refined, [False, True, False])
    assert result.verification.passed.all()
    np.testing.assert_array_equal(result.verification.defect, [1e-6, 1e-6, 1e-6])
    np.testing.assert_array_equal(result.solution.tf, [81.0, 161.0, 81.0])


def test_the_cli_keeps_compiled_programs_between_runs_unless_told_otherwise(tmp_path):
    # Each CLI call is a fresh process that would otherwise compile the pipeline again.
    from landing_jax.cli import compilation_cache_dir

    assert compilation_cache_dir({}) == Path.home() / ".cache" / "landing_jax"
    assert compilation_cache_dir({"XDG_CACHE_HOME": str(tmp_path)}) == tmp_path / "landing_jax"
    assert compilation_cache_dir({"LANDING_JAX_CACHE_DIR": str(tmp_path / "c")}) == tmp_path / "c"
    assert compilation_cache_dir({"LANDING_JAX_CACHE_DIR": ""}) is None
    # a cache the user configured for JAX is left as it is
    assert compilation_cache_dir({"JAX_COMPILATION_CACHE_DIR": str(tmp_path),
                                  "LANDING_JAX_CACHE_DIR": str(tmp_path / "c")}) is None


def test_the_cli_runs_on_one_device_unless_told_to_split_the_cpu_into_host_devices():
    # `python -m landing_jax` calls `_use_host_devices()` before JAX starts: one device (where
    # `solve` runs concurrent sub-batches), or LANDING_JAX_HOST_DEVICES host devices.
    # `use_host_devices()` alone asks for one per core. Environments here are plain dicts, so
    # nothing of this process changes.
    from landing_jax import use_host_devices
    from landing_jax._devices import usable_cores
    from landing_jax.cli import _use_host_devices

    flag = "--xla_force_host_platform_device_count"
    env = {}
    assert _use_host_devices(env) == 1 and "XLA_FLAGS" not in env
    env = {"LANDING_JAX_HOST_DEVICES": "2"}
    assert _use_host_devices(env) == 2 and env["XLA_FLAGS"] == f"{flag}=2"
    env = {}
    assert use_host_devices(environ=env) == usable_cores()
    assert env.get("XLA_FLAGS", "") == (f"{flag}={usable_cores()}" if usable_cores() > 1 else "")
    env = {"LANDING_JAX_HOST_DEVICES": "3", "XLA_FLAGS": "--xla_dump_to=/tmp/d"}
    assert use_host_devices(environ=env) == 3 and env["XLA_FLAGS"] == f"--xla_dump_to=/tmp/d {flag}=3"
    env = {"LANDING_JAX_HOST_DEVICES": "1"}
    assert use_host_devices(environ=env) == 1 and "XLA_FLAGS" not in env
    # a count the user gave XLA is left as it is
    env = {"XLA_FLAGS": f"{flag}=5", "LANDING_JAX_HOST_DEVICES": "2"}
    assert use_host_devices(environ=env) == 5 and env["XLA_FLAGS"] == f"{flag}=5"
    with pytest.raises(ValueError, match="at least 1"):
        use_host_devices(0, environ={})


def test_rotated_yaw_candidates_are_chosen_on_the_command_line():
    from landing_jax.cli import UsageError, _rotated_yaw
    from landing_jax.pipeline import ROTATED_YAW

    assert _rotated_yaw(None) is None and len(ROTATED_YAW) == 2  # None: the problem's default
    assert _rotated_yaw("none") == ()
    assert _rotated_yaw("1.5, -0.5") == (1.5, -0.5)
    with pytest.raises(UsageError, match="--rotated-yaw"):
        _rotated_yaw("pi/2")
