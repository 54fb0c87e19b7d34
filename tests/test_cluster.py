"""Datasets and large batches on a real local cluster: two Dask worker processes on loopback.

Where a test is about the engine (what is written, what survives a killed worker, who may
write), the solver is the stand-in of tests/test_dataset.py (a deterministic function of x0),
wrapped to leave a marker file per call, which says which process solved which chunk; one test
runs the real `landing_jax.solve`. Skipped when the `cluster` extra is not installed
(`pip install -e '.[cluster]'`).
"""

import hashlib
import json
import os
import signal
import threading
import time
import uuid
import warnings
from pathlib import Path

import jax
import numpy as np
import pytest

pytest.importorskip("distributed")

from test_dataset import FakeSolution, FakeSolve, assert_same_dataset, chunk_files, fake_fields  # noqa: E402

import landing_jax  # noqa: E402
from landing_jax import cluster as lc  # noqa: E402
from landing_jax._devices import usable_cores  # noqa: E402
from landing_jax.cluster._worker import worker_info  # noqa: E402
from landing_jax.data import (  # noqa: E402
    DatasetLockedError,
    DatasetWarning,
    chunk_path,
    generate_dataset,
    load_dataset,
    sample_dataset_x0,
)


def x0_hash(x0) -> str:
    return hashlib.sha1(np.ascontiguousarray(x0, dtype=np.float64).tobytes()).hexdigest()[:16]


class MarkedSolve:
    """The stand-in solver (`fake_fields`), leaving `<hash of x0>.<pid>.<uuid>` in `marker_dir`
    when a call starts; it then sleeps `sleep` seconds, and, while the file `hold` names
    exists, waits."""

    def __init__(self, marker_dir, sleep=0.0, hold=None):
        self.marker_dir = str(marker_dir)
        self.sleep = sleep
        self.hold = None if hold is None else str(hold)

    def __call__(self, x0, **kwargs):
        Path(self.marker_dir, f"{x0_hash(x0)}.{os.getpid()}.{uuid.uuid4().hex[:6]}").touch()
        time.sleep(self.sleep)
        while self.hold is not None and os.path.exists(self.hold):
            time.sleep(0.02)
        return FakeSolution(**fake_fields(x0, **kwargs))


def runs(marker_dir, x0):
    """The process ids that started solving x0, in no particular order."""
    return [int(p.name.split(".")[1]) for p in Path(marker_dir).glob(f"{x0_hash(x0)}.*")]


def chunk_x0(n_paths, seed, chunk_size, index):
    return sample_dataset_x0(n_paths, seed)[index * chunk_size : (index + 1) * chunk_size]


@pytest.fixture(scope="module")
def cluster():
    with lc.connect("local:2") as running:
        yield running


@pytest.fixture
def two_workers(cluster):
    """The cluster, with both workers up (a test before may have killed one)."""
    cluster.client.wait_for_workers(2, timeout=60)
    return cluster


def test_a_dataset_made_on_two_workers_is_identical_to_a_single_process_run(two_workers, tmp_path):
    solve = MarkedSolve(tmp_path / "marks")
    (tmp_path / "marks").mkdir()
    args = dict(n_paths=22, seed=3, chunk_size=4, solve_fn=solve, progress=False,
                solve_kwargs={"n_times": 7})
    out = lc.generate_dataset(tmp_path / "cluster", cluster=two_workers, **args)
    reference = generate_dataset(tmp_path / "single", **args)

    assert out == tmp_path / "cluster"
    assert chunk_files(out) == chunk_files(reference) == [f"chunk_{i:05d}.npz" for i in range(6)]
    assert_same_dataset(load_dataset(out), load_dataset(reference))
    assert json.loads((out / "manifest.json").read_text()) == json.loads((reference / "manifest.json").read_text())
    # Both workers solved chunks (6 chunks of 4 rows), and no process but them did.
    workers = set(two_workers.worker_pids().values())
    cluster_pids = [pid for i in range(6) for pid in runs(tmp_path / "marks", chunk_x0(22, 3, 4, i))]
    assert len(cluster_pids) == 6 + 6  # once on the cluster, once in this process
    assert set(cluster_pids) - {os.getpid()} <= workers
    assert not [p for p in out.iterdir() if p.name.endswith(".tmp")]


@pytest.mark.skipif(usable_cores() < 2, reason="needs two cores to give each worker its own")
def test_local_workers_are_pinned_to_their_own_cores_before_jax_starts(two_workers, tmp_path):
    # A task runs on each worker first (the set-up is done by a worker's first task).
    lc.generate_dataset(tmp_path, 4, cluster=two_workers, chunk_size=1, solve_fn=FakeSolve(sleep=0.3),
                        progress=False)
    infos = [i for i in two_workers.client.run(worker_info).values() if i["applied"] is not None]
    assert infos, "no worker has run a task"
    shares = [set(i["cores"]) for i in infos]
    for a in range(len(shares)):
        for b in range(a + 1, len(shares)):
            assert not shares[a] & shares[b]
    assert set().union(*shares) <= set(os.sched_getaffinity(0))
    assert all(i["applied"].x64 for i in infos)  # the driver's precision (conftest enables x64)


def test_core_shares_are_disjoint_and_cover_the_cores():
    assert lc.core_shares([0, 1], 2) == ((0,), (1,))
    assert lc.core_shares([0, 1, 2, 3, 4], 2) == ((0, 1), (2, 3, 4))
    assert lc.core_shares([4, 5, 6, 7], 4) == ((4,), (5,), (6,), (7,))
    assert lc.core_shares([0, 1], 3) == ((0,), (1,), (0,))  # oversubscribed: in turn


def test_a_worker_killed_mid_chunk_leaves_a_complete_dataset_each_chunk_once(two_workers, tmp_path):
    n_paths, seed, chunk_size, victim_chunk = 16, 5, 2, 3
    marks = tmp_path / "marks"
    marks.mkdir()
    solve = MarkedSolve(marks, sleep=0.5)
    killed = []

    def kill_the_worker_of_the_victim_chunk():
        x0 = chunk_x0(n_paths, seed, chunk_size, victim_chunk)
        deadline = time.monotonic() + 60
        while not runs(marks, x0) and time.monotonic() < deadline:
            time.sleep(0.005)
        pids = runs(marks, x0)
        if pids:  # mid-chunk: the stand-in sleeps 0.5 s after leaving its marker
            os.kill(pids[0], signal.SIGKILL)
            killed.append(pids[0])

    killer = threading.Thread(target=kill_the_worker_of_the_victim_chunk)
    killer.start()
    out = lc.generate_dataset(tmp_path / "ds", n_paths, seed=seed, chunk_size=chunk_size, cluster=two_workers,
                              solve_fn=solve, progress=False)
    killer.join()
    assert killed, "the victim chunk never started"
    assert killed[0] in runs(marks, chunk_x0(n_paths, seed, chunk_size, victim_chunk))

    # Complete: every chunk present and valid (load_dataset reads and checks each), each once.
    assert chunk_files(out) == [f"chunk_{i:05d}.npz" for i in range(n_paths // chunk_size)]
    data = load_dataset(out)
    np.testing.assert_array_equal(data["path_index"], np.arange(n_paths))
    np.testing.assert_array_equal(data["x0"], sample_dataset_x0(n_paths, seed))
    assert not [p for p in out.iterdir() if p.name.endswith(".tmp")]
    # The victim chunk ran again, in another process; each other chunk ran once.
    again = runs(marks, chunk_x0(n_paths, seed, chunk_size, victim_chunk))
    assert len(again) == 2 and again[0] != again[1]
    for i in set(range(n_paths // chunk_size)) - {victim_chunk}:
        assert len(runs(marks, chunk_x0(n_paths, seed, chunk_size, i))) == 1, i
    reference = generate_dataset(tmp_path / "ref", n_paths, seed=seed, chunk_size=chunk_size, solve_fn=FakeSolve(),
                                 progress=False)
    assert_same_dataset(data, load_dataset(reference))


def test_a_corrupt_chunk_on_disk_is_solved_again(two_workers, tmp_path):
    marks = tmp_path / "marks"
    marks.mkdir()
    args = dict(n_paths=12, seed=2, chunk_size=4, cluster=two_workers, solve_fn=MarkedSolve(marks),
                progress=False)
    out = lc.generate_dataset(tmp_path / "ds", **args)
    before = load_dataset(out)
    raw = chunk_path(out, 1).read_bytes()
    chunk_path(out, 1).write_bytes(raw[: len(raw) // 2])

    with pytest.warns(DatasetWarning, match="chunk_00001.npz"):
        lc.generate_dataset(tmp_path / "ds", **args)
    assert [len(runs(marks, chunk_x0(12, 2, 4, i))) for i in range(3)] == [1, 2, 1]
    assert_same_dataset(load_dataset(out), before)


def snapshot(directory):
    return {p.name: (p.stat().st_mtime_ns, p.read_bytes()) for p in sorted(Path(directory).iterdir())}


def test_a_second_driver_on_the_same_directory_stops_with_a_clear_error_and_touches_nothing(
        two_workers, tmp_path):
    hold = tmp_path / "hold"
    hold.touch()
    marks = tmp_path / "marks"
    marks.mkdir()
    out = tmp_path / "ds"
    args = dict(n_paths=8, seed=1, chunk_size=4, progress=False)
    first = threading.Thread(target=lc.generate_dataset, args=(out,),
                             kwargs=dict(cluster=two_workers, solve_fn=MarkedSolve(marks, hold=hold), **args))
    first.start()
    try:
        deadline = time.monotonic() + 60
        while len(list(marks.iterdir())) < 2:  # both chunks are being solved, and held
            assert time.monotonic() < deadline, "the first driver's chunks did not start"
            time.sleep(0.01)
        # A temp file as a killed writer would leave it: the first driver removes those only
        # at its start and its end, and the second must not.
        (out / ".chunk_00001.npz.abc.tmp").write_bytes(b"partial")
        before = snapshot(out)
        for second in (lambda: lc.generate_dataset(out, cluster=two_workers, solve_fn=FakeSolve(), **args),
                       lambda: generate_dataset(out, solve_fn=FakeSolve(), **args)):
            with pytest.raises(DatasetLockedError, match=rf"{out} is being generated by pid {os.getpid()}"):
                second()
            assert snapshot(out) == before
    finally:
        hold.unlink()
        first.join()
    assert_same_dataset(load_dataset(out), load_dataset(generate_dataset(tmp_path / "ref", solve_fn=FakeSolve(),
                                                                          **args)))


def test_a_dataset_warning_raised_on_a_worker_reaches_the_driver(two_workers, tmp_path):
    def solve(x0, **kwargs):
        fields = fake_fields(x0)
        fields["success"][:] = True  # failed rows (NaN) marked successful
        return FakeSolution(**fields)

    assert (sample_dataset_x0(40)[:, 0] > 4.0).any()  # the stand-in fails some of these rows
    with pytest.warns(DatasetWarning, match="non-finite values"):
        lc.generate_dataset(tmp_path, 40, chunk_size=20, cluster=two_workers, solve_fn=solve, progress=False)


def fake_landing_solve(x0, **kwargs):
    """The stand-in's fields as a `landing_jax.LandingSolution` (what `landing_jax.solve` returns)."""
    return landing_jax.LandingSolution(**fake_fields(x0, **kwargs))


def test_solve_many_returns_every_row_in_input_order(two_workers, tmp_path):
    x0 = sample_dataset_x0(11, seed=9)
    many = lc.solve_many(x0, cluster=two_workers, chunk_size=4, solve_fn=fake_landing_solve, n_times=6)
    whole = fake_fields(x0, n_times=6)
    assert type(many) is landing_jax.LandingSolution
    for key, value in whole.items():
        assert type(getattr(many, key)) is np.ndarray and getattr(many, key).shape == value.shape, key
        np.testing.assert_array_equal(getattr(many, key), value, err_msg=key)

    # A second driver joins the running cluster by its address.
    with lc.connect(two_workers.address) as joined:
        one = lc.solve_many(x0[0], cluster=joined, solve_fn=fake_landing_solve, n_times=6)
    np.testing.assert_array_equal(one.cost, whole["cost"][:1])

    with pytest.raises(ValueError, match=r"shape \(12,\) or \(B, 12\)"):
        lc.solve_many(np.zeros((3, 11)), cluster=two_workers)


def test_a_solver_error_on_a_worker_is_raised_in_the_driver(two_workers, tmp_path):
    with pytest.raises(RuntimeError, match="simulated crash"):
        lc.solve_many(np.zeros((8, 12)), cluster=two_workers, chunk_size=4, solve_fn=FakeSolve(raise_on_call=1))


def test_solve_many_with_the_real_solver_is_bit_identical_to_landing_jax_solve(two_workers):
    # The pipeline of tests/test_pipeline.py on its batch size (4): solved here first, so the
    # worker loads the program from the session's compilation cache, which the workers share
    # (and which tests/test_pipeline.py may have filled already). Four rows are one program
    # both here and on a worker with one core, so the answers are the same bits.
    from test_pipeline import OPTIONS

    x0 = sample_dataset_x0(3, seed=21)
    local = jax.tree.map(np.asarray, landing_jax.solve(x0, **OPTIONS))
    many = lc.solve_many(x0, cluster=two_workers, **OPTIONS)
    assert type(many) is type(local) and many.success.all()
    for key, value in vars(local).items():
        if value is not None:
            np.testing.assert_array_equal(getattr(many, key), value, err_msg=key)


def test_the_cluster_spec_is_checked():
    with pytest.raises(ValueError, match="'local:N' takes a number"):
        lc.connect("local:two")
    with pytest.raises(ValueError, match="at least 1 worker"):
        lc.connect("local:0")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(OSError, match="cannot join the cluster at tcp://127.0.0.1:9"):
            lc.connect("127.0.0.1:9", timeout=2)


def test_the_command_line_refuses_an_unusable_cluster_spec_with_one_line(tmp_path, capsys):
    from landing_jax.cli import main

    assert main(["dataset", "--out", str(tmp_path / "ds"), "--n-paths", "2", "--cluster", "local:x",
                 "--no-progress"]) == 2
    assert "error: --cluster local:x: 'local:N' takes a number of workers, not 'x'" in capsys.readouterr().err
    assert not (tmp_path / "ds").exists()
