"""The dataset layer: chunked, resumable generation of optimal landings and the training pairs.

The solver is replaced by a fake (a deterministic function of x0, some rows failed), so these
tests specify only storage: what is written, what is loaded, what survives an interruption.
"""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from landing_jax import Status
from landing_jax.data import (
    DatasetWarning,
    chunk_path,
    export_pairs,
    generate_dataset,
    load_dataset,
    sample_dataset_x0,
    training_pairs,
)
from landing_jax.models import in_initial_set

TESTS_DIR = Path(__file__).resolve().parent
M = 10  # sample times per path in the fake (the real solver's default is 100)


@dataclasses.dataclass
class FakeSolution:
    """The fields of landing_jax.LandingSolution, filled with synthetic numbers."""

    x0: np.ndarray
    success: np.ndarray
    status: np.ndarray
    tf: np.ndarray
    cost: np.ndarray
    t: np.ndarray
    x: np.ndarray
    lam: np.ndarray
    u: np.ndarray
    thrust: np.ndarray
    cost_to_go: np.ndarray
    in_initial_set: np.ndarray
    error: np.ndarray
    iterations: np.ndarray
    homotopy_steps: np.ndarray
    candidate: np.ndarray


def fake_fields(x0, n_times=M, nan_failed=True):
    """Synthetic solution fields for x0 (B, 12): paths with x0[:, 0] > 4 fail (about 30%)."""
    x0 = np.asarray(x0, dtype=np.float64)
    b = x0.shape[0]
    failed = x0[:, 0] > 4.0
    tf = 2.0 + 0.1 * x0[:, 2]
    t = np.linspace(0.0, 1.0, n_times)[None] * tf[:, None]
    s = 1.0 - t / tf[:, None]
    x = x0[:, None, :] * s[..., None]
    lam = np.sin(x) + t[..., None]
    u = np.stack([19.62 + s, s**2, -s, 0.1 * s], axis=-1)
    cost_to_go = tf[:, None] * s**2 + x0[:, 3:4] * s
    fields = dict(
        x0=x0,
        success=~failed,
        status=np.where(failed, int(Status.MAX_ITERATIONS), int(Status.SUCCESS)),
        tf=tf,
        cost=cost_to_go[:, 0].copy(),
        t=t,
        x=x,
        lam=lam,
        u=u,
        thrust=u / 4.0,
        cost_to_go=cost_to_go,
        in_initial_set=np.ones(b, dtype=bool),
        error=np.full(b, 1e-8),
        iterations=np.full(b, 7),
        homotopy_steps=np.full(b, 3),
        candidate=np.zeros(b, dtype=int),
    )
    if nan_failed:
        for key in ("tf", "cost", "t", "x", "lam", "u", "thrust", "cost_to_go"):
            fields[key][failed] = np.nan
    return fields


class FakeSolve:
    """A fake `solve_fn` that records its calls; optionally sleeps or raises on a given call."""

    def __init__(self, sleep=0.0, raise_on_call=None, nan_failed=True):
        self.calls = []
        self.sleep = sleep
        self.raise_on_call = raise_on_call
        self.nan_failed = nan_failed

    def __call__(self, x0, **kwargs):
        self.calls.append((np.array(x0), kwargs))
        if self.raise_on_call is not None and len(self.calls) == self.raise_on_call:
            raise RuntimeError("simulated crash of the solver")
        if self.sleep:
            time.sleep(self.sleep)
        return FakeSolution(**fake_fields(x0, nan_failed=self.nan_failed, **kwargs))


def assert_same_dataset(a, b):
    """Two loaded datasets hold the same keys and byte-equal arrays."""
    assert sorted(a) == sorted(b)
    for key in a:
        assert a[key].dtype == b[key].dtype, key
        assert a[key].shape == b[key].shape, key
        assert a[key].tobytes() == b[key].tobytes(), key


def chunk_files(out_dir):
    return sorted(p.name for p in Path(out_dir).glob("chunk_*.npz"))


def test_chunks_are_written_and_loaded_back(tmp_path):
    solve = FakeSolve()
    out = generate_dataset(
        tmp_path / "ds", 10, seed=3, chunk_size=4, solve_fn=solve, progress=False
    )
    assert out == tmp_path / "ds"
    assert chunk_files(out) == ["chunk_00000.npz", "chunk_00001.npz", "chunk_00002.npz"]
    assert [len(x0) for x0, _ in solve.calls] == [4, 4, 2]

    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["n_paths"] == 10 and manifest["seed"] == 3 and manifest["chunk_size"] == 4
    assert manifest["format_version"] == 1 and manifest["options"] == {}

    with np.load(chunk_path(out, 1)) as chunk:
        assert int(chunk["chunk_index"]) == 1 and int(chunk["seed"]) == 3
        np.testing.assert_array_equal(chunk["x0"], sample_dataset_x0(10, seed=3)[4:8])

    data = load_dataset(out)
    x0 = sample_dataset_x0(10, seed=3)
    np.testing.assert_array_equal(data["x0"], x0)
    expected = fake_fields(x0)
    shapes = {"x0": (10, 12), "success": (10,), "status": (10,), "tf": (10,), "cost": (10,),
              "t": (10, M), "x": (10, M, 12), "lam": (10, M, 12), "u": (10, M, 4),
              "thrust": (10, M, 4), "cost_to_go": (10, M)}  # fmt: skip
    for key, shape in shapes.items():
        assert data[key].shape == shape, key
        np.testing.assert_array_equal(data[key], expected[key], err_msg=key)
    assert data["success"].dtype == bool and data["status"].dtype == np.int64
    np.testing.assert_array_equal(data["path_index"], np.arange(10))


def test_failed_paths_are_kept_with_their_status_but_never_in_the_pairs(tmp_path):
    generate_dataset(tmp_path, 40, seed=1, chunk_size=16, solve_fn=FakeSolve(), progress=False)
    data = load_dataset(tmp_path)
    failed = ~data["success"]
    assert 0 < failed.sum() < 40  # the fake fails some paths
    assert (data["status"][failed] == Status.MAX_ITERATIONS).all()
    assert (data["status"][~failed] == Status.SUCCESS).all()
    for key in ("tf", "cost", "t", "x", "lam", "u", "cost_to_go"):
        assert np.isnan(data[key][failed]).all(), key
        assert np.isfinite(data[key][~failed]).all(), key

    pairs = training_pairs(data)
    n_success = int(data["success"].sum())
    assert pairs["x"].shape == (M * n_success, 12)
    assert pairs["costate"].shape == (M * n_success, 12)
    assert pairs["control"].shape == (M * n_success, 4)
    for key in ("time_to_go", "value", "path"):
        assert pairs[key].shape == (M * n_success,), key
    np.testing.assert_array_equal(np.unique(pairs["path"]), np.flatnonzero(data["success"]))
    for key in ("x", "time_to_go", "value", "costate"):
        assert np.isfinite(pairs[key]).all(), key

    # Labels: the j-th pair of path p is its state at t_j, with tf - t_j, V and lambda there.
    p = int(np.flatnonzero(data["success"])[0])
    rows = pairs["path"] == p
    np.testing.assert_array_equal(pairs["x"][rows], data["x"][p])
    np.testing.assert_array_equal(pairs["costate"][rows], data["lam"][p])
    np.testing.assert_array_equal(pairs["value"][rows], data["cost_to_go"][p])
    np.testing.assert_allclose(pairs["time_to_go"][rows], data["tf"][p] - data["t"][p], atol=1e-15)
    assert pairs["time_to_go"][rows][0] == pytest.approx(data["tf"][p])
    assert pairs["time_to_go"][rows][-1] == pytest.approx(0.0, abs=1e-12)


def test_with_100_times_per_path_there_are_100_pairs_per_successful_path(tmp_path):
    solve = FakeSolve()
    generate_dataset(tmp_path, 12, solve_fn=solve, progress=False, solve_kwargs={"n_times": 100})
    assert solve.calls[0][1] == {"n_times": 100}
    data = load_dataset(tmp_path)
    assert training_pairs(data)["x"].shape == (100 * int(data["success"].sum()), 12)


def test_failed_rows_are_stored_as_nan_whatever_the_solver_left_in_them(tmp_path):
    generate_dataset(tmp_path, 20, solve_fn=FakeSolve(nan_failed=False), progress=False)
    data = load_dataset(tmp_path)
    failed = ~data["success"]
    assert failed.any()
    for key in ("tf", "cost", "t", "x", "lam", "u", "thrust", "cost_to_go"):
        assert np.isnan(data[key][failed]).all(), key
    assert not np.isin(np.flatnonzero(failed), training_pairs(data)["path"]).any()


def test_export_pairs_writes_one_file_loaded_in_one_line(tmp_path):
    generate_dataset(tmp_path / "ds", 20, chunk_size=8, solve_fn=FakeSolve(), progress=False)
    path = export_pairs(tmp_path / "ds", tmp_path / "pairs.npz")
    assert path == tmp_path / "pairs.npz"

    pairs = np.load(path)

    expected = training_pairs(load_dataset(tmp_path / "ds"))
    for key, value in expected.items():
        np.testing.assert_array_equal(pairs[key], value, err_msg=key)
    assert int(pairs["n_paths"]) == 20
    assert int(pairs["n_success"]) * M == len(pairs["x"])
    assert export_pairs(tmp_path / "ds") == tmp_path / "ds" / "pairs.npz"


def test_resume_after_deleting_one_chunk_remakes_only_that_chunk(tmp_path):
    generate_dataset(tmp_path, 20, chunk_size=5, solve_fn=FakeSolve(), progress=False)
    before = load_dataset(tmp_path)
    chunk_path(tmp_path, 2).unlink()

    solve = FakeSolve()
    generate_dataset(tmp_path, 20, chunk_size=5, solve_fn=solve, progress=False)
    assert len(solve.calls) == 1
    np.testing.assert_array_equal(solve.calls[0][0], sample_dataset_x0(20)[10:15])
    assert_same_dataset(load_dataset(tmp_path), before)

    # A complete dataset is not solved again.
    solve = FakeSolve()
    generate_dataset(tmp_path, 20, chunk_size=5, solve_fn=solve, progress=False)
    assert solve.calls == []


@pytest.mark.parametrize("damage", ["truncate", "garbage", "empty"])
def test_a_corrupt_chunk_is_detected_on_load_and_remade_on_resume(tmp_path, damage):
    generate_dataset(tmp_path, 12, chunk_size=4, solve_fn=FakeSolve(), progress=False)
    before = load_dataset(tmp_path)
    bad = chunk_path(tmp_path, 1)
    raw = bad.read_bytes()
    if damage == "truncate":
        bad.write_bytes(raw[: len(raw) // 2])
    elif damage == "garbage":  # the zip directory is intact, an array's bytes are not
        middle = len(raw) // 2
        bad.write_bytes(raw[:middle] + bytes(64) + raw[middle + 64 :])
    else:
        bad.write_bytes(b"")

    with pytest.raises(ValueError, match="chunk_00001.npz"):
        load_dataset(tmp_path)

    solve = FakeSolve()
    with pytest.warns(DatasetWarning, match="chunk_00001.npz"):
        generate_dataset(tmp_path, 12, chunk_size=4, solve_fn=solve, progress=False)
    assert len(solve.calls) == 1
    assert_same_dataset(load_dataset(tmp_path), before)


def test_a_chunk_made_from_other_initial_states_is_remade(tmp_path):
    generate_dataset(tmp_path, 8, chunk_size=4, solve_fn=FakeSolve(), progress=False)
    before = load_dataset(tmp_path)
    path = chunk_path(tmp_path, 0)
    with np.load(path) as chunk:
        arrays = dict(chunk)
    arrays["x0"] = arrays["x0"] + 1.0
    np.savez(path, **arrays)

    solve = FakeSolve()
    with pytest.warns(DatasetWarning, match="other initial states"):
        generate_dataset(tmp_path, 8, chunk_size=4, solve_fn=solve, progress=False)
    assert len(solve.calls) == 1
    assert_same_dataset(load_dataset(tmp_path), before)


def test_an_interrupted_run_keeps_finished_chunks_and_a_rerun_completes_it(tmp_path):
    reference = load_dataset(
        generate_dataset(tmp_path / "ref", 22, chunk_size=5, solve_fn=FakeSolve(), progress=False)
    )

    crashing = FakeSolve(raise_on_call=3)
    with pytest.raises(RuntimeError, match="simulated crash"):
        generate_dataset(tmp_path / "ds", 22, chunk_size=5, solve_fn=crashing, progress=False)
    assert chunk_files(tmp_path / "ds") == ["chunk_00000.npz", "chunk_00001.npz"]
    assert not [p for p in (tmp_path / "ds").iterdir() if p.name.endswith(".tmp")]
    with pytest.raises(ValueError, match="incomplete"):
        load_dataset(tmp_path / "ds")
    partial = load_dataset(tmp_path / "ds", allow_partial=True)
    np.testing.assert_array_equal(partial["path_index"], np.arange(10))

    solve = FakeSolve()
    generate_dataset(tmp_path / "ds", 22, chunk_size=5, solve_fn=solve, progress=False)
    assert len(solve.calls) == 3  # chunks 2, 3, 4
    assert_same_dataset(load_dataset(tmp_path / "ds"), reference)


@pytest.mark.parametrize(
    "change",
    [{"n_paths": 11}, {"seed": 1}, {"chunk_size": 3}, {"solve_kwargs": {"n_times": 50}}],
)
def test_resuming_with_other_arguments_than_the_manifest_raises(tmp_path, change):
    args = {"n_paths": 10, "seed": 0, "chunk_size": 4, "solve_kwargs": None}
    generate_dataset(tmp_path, **args, solve_fn=FakeSolve(), progress=False)
    solve = FakeSolve()
    name = next(iter(change))
    with pytest.raises(ValueError, match=name.replace("solve_kwargs", "options")):
        generate_dataset(tmp_path, **{**args, **change}, solve_fn=solve, progress=False)
    assert solve.calls == []


def test_initial_states_depend_only_on_the_seed(tmp_path):
    x0 = sample_dataset_x0(30, seed=5)
    assert x0.shape == (30, 12) and x0.dtype == np.float64
    assert np.asarray(in_initial_set(x0)).all()
    np.testing.assert_array_equal(sample_dataset_x0(30, seed=5), x0)
    assert not np.array_equal(sample_dataset_x0(30, seed=6), x0)

    for name, chunk_size in (("a", 7), ("b", 30)):
        generate_dataset(tmp_path / name, 30, seed=5, chunk_size=chunk_size, solve_fn=FakeSolve(),
                         progress=False)  # fmt: skip
    a, b = load_dataset(tmp_path / "a"), load_dataset(tmp_path / "b")
    np.testing.assert_array_equal(a["x0"], x0)
    assert_same_dataset(a, b)  # the chunking changes nothing in the data


def test_a_solver_result_for_other_rows_is_refused(tmp_path):
    def wrong_rows(x0, **kwargs):
        return FakeSolution(**fake_fields(np.asarray(x0)[::-1]))

    with pytest.raises(ValueError, match="other initial states"):
        generate_dataset(tmp_path, 4, solve_fn=wrong_rows, progress=False)
    assert chunk_files(tmp_path) == []


def test_the_landing_solution_class_is_accepted(tmp_path):
    import jax.numpy as jnp

    from landing_jax.pipeline._solution import LandingSolution

    def solve(x0, **kwargs):
        return LandingSolution(**{k: jnp.asarray(v) for k, v in fake_fields(x0).items()})

    generate_dataset(tmp_path / "real", 6, chunk_size=4, solve_fn=solve, progress=False)
    generate_dataset(tmp_path / "fake", 6, chunk_size=4, solve_fn=FakeSolve(), progress=False)
    assert_same_dataset(load_dataset(tmp_path / "real"), load_dataset(tmp_path / "fake"))


def test_a_killed_process_leaves_a_dataset_that_resumes_to_the_uninterrupted_result(tmp_path):
    n_paths, chunk_size = 24, 3  # 8 chunks, 0.4 s each in the child
    out = tmp_path / "killed"
    script = textwrap.dedent(
        f"""
        import sys
        import jax
        jax.config.update("jax_enable_x64", True)
        sys.path.insert(0, {str(TESTS_DIR)!r})
        from test_dataset import FakeSolve
        from landing_jax.data import generate_dataset
        generate_dataset({str(out)!r}, {n_paths}, seed=7, chunk_size={chunk_size},
                         solve_fn=FakeSolve(sleep=0.4), progress=False)
        """
    )
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    child = subprocess.Popen([sys.executable, "-c", script], env=env, cwd=TESTS_DIR.parent)
    try:
        deadline = time.monotonic() + 60.0
        while not chunk_path(out, 0).exists():
            assert child.poll() is None, "the generating process ended before its first chunk"
            assert time.monotonic() < deadline, "no chunk written within 60 s"
            time.sleep(0.01)
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=30)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    assert child.returncode == -signal.SIGKILL
    n_left = len(chunk_files(out))
    assert 1 <= n_left < n_paths // chunk_size, "the process was not killed mid-way"

    solve = FakeSolve()
    generate_dataset(out, n_paths, seed=7, chunk_size=chunk_size, solve_fn=solve, progress=False)
    assert len(solve.calls) == n_paths // chunk_size - n_left
    assert not [p for p in out.iterdir() if p.name.endswith(".tmp")]

    reference = generate_dataset(
        tmp_path / "ref", n_paths, seed=7, chunk_size=chunk_size, solve_fn=FakeSolve(),
        progress=False,
    )
    assert_same_dataset(load_dataset(out), load_dataset(reference))
