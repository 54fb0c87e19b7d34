"""Benchmark: datasets on a local cluster against one process, and the numbers of a cost model.

    nice -n 10 python experiments/bench_cluster.py --n-paths 512
    nice -n 10 python experiments/bench_cluster.py overhead
    nice -n 10 python experiments/bench_cluster.py identity --n-paths 64
    nice -n 10 python experiments/bench_cluster.py engines --engine dask   # or ray, where installed

`paths` (the default): the same dataset (`--n-paths` paths, seed `--seed`, chunks of
`--chunk-size`, the shipped `landing_jax.solve`) made, each in a fresh directory, by
`landing_jax.data.generate_dataset` in this process (`one_process`), then by
`landing_jax.cluster.generate_dataset` on local clusters (`--modes`): `cluster_1`, `cluster_2`
(the workers pinned to their own cores) and `cluster_2_unpinned`; `--rounds` times, alternated.
Per cluster it reports the start-up time (`connect` until every worker is up), each worker's
first and second warm-up chunk (a chunk of other states, seed + 1, on that worker alone: the
first one imports landing_jax and loads or compiles the programs, `compile_s` is first minus
second), then paths per second of the dataset run, its ratio to `one_process`, and how far the
cluster's dataset is from the one-process dataset (success and status equal, largest cost and
t_f differences, and whether every array is byte-identical).

`overhead`: the engine's cost per chunk. A stand-in solve that costs nothing and returns a
chunk of the real size (`--chunk-size` paths, 100 sample times); `--n-chunks` chunks made in
this process and on `local:2`: wall time per chunk, the cluster's per-chunk overhead (wall
time x workers / chunks: the worker time a chunk costs beyond its solve, with the atomic write),
and the driver's CPU time per chunk (this process runs Dask's scheduler too): where the driver
becomes the limit of a large cluster.

`identity`: one process and `local:2` with the shipped `landing_jax.solve` (its programs have
one size whatever the batch and the worker's cores): the two datasets must be byte-identical.

`model`: the cost model of docs/cluster.md for N machines like this one, from the JSON files of
`paths` and `overhead` (`--paths-json`, `--overhead-json`, `--total-paths`).

`engines`: Ray or Dask distributed (whichever `--engine` names and is installed) on 2 worker
processes: start-up, the round trip of one empty task, the throughput of 1000 empty tasks, a
chunk-sized (870 kB) result, the memory of the processes, and what happens when a worker running
a task is killed with SIGKILL (do all results come back, how long after the kill, and does the
cluster get its worker back).

The last printed line is one JSON object with everything measured; it is also written to
`--out` (default results/bench_cluster_<command>.json). Run with `nice -n 10`.
"""

import argparse
import json
import os
import resource
import shutil
import signal
import sys
import tempfile
import time
from pathlib import Path


def load() -> list[float]:
    return [round(v, 2) for v in os.getloadavg()]


def cpu_seconds() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


# ----------------------------------------------------------------------------------------------
# paths: one process against local clusters


def _timed_chunk(x0, options):
    """A warm-up task: solve one chunk here (on a worker), return the seconds it took."""
    import landing_jax

    t = time.perf_counter()
    landing_jax.solve(x0, **options)
    return time.perf_counter() - t, os.getpid(), sorted(os.sched_getaffinity(0))


def _compare(a, b) -> dict:
    import numpy as np

    same_bytes = sorted(a) == sorted(b) and all(
        a[k].dtype == b[k].dtype and a[k].shape == b[k].shape and a[k].tobytes() == b[k].tobytes() for k in a)
    both = a["success"] & b["success"]
    return {
        "byte_identical": bool(same_bytes),
        "success_equal": bool(np.array_equal(a["success"], b["success"])),
        "status_equal": bool(np.array_equal(a["status"], b["status"])),
        "max_cost_diff": float(np.max(np.abs(a["cost"][both] - b["cost"][both]), initial=0.0)),
        "max_tf_diff": float(np.max(np.abs(a["tf"][both] - b["tf"][both]), initial=0.0)),
    }


def _one_round(args, work: Path, warm_x0) -> dict:
    """One process, then each cluster mode, on the same dataset; returns {mode: measurements}."""
    from landing_jax import cluster as lc
    from landing_jax.data import generate_dataset, load_dataset

    modes = {}
    # one process: a warm-up chunk (loads or compiles), then the dataset
    first, *_ = _timed_chunk(warm_x0, {})
    second, *_ = _timed_chunk(warm_x0, {})
    cpu, t = cpu_seconds(), time.perf_counter()
    generate_dataset(work / "one_process", args.n_paths, seed=args.seed, chunk_size=args.chunk_size, progress=False)
    wall = time.perf_counter() - t
    reference = load_dataset(work / "one_process")
    modes["one_process"] = {
        "first_chunk_s": first, "second_chunk_s": second, "compile_s": first - second, "wall_s": wall,
        "paths_per_s": args.n_paths / wall, "cpu_per_wall": (cpu_seconds() - cpu) / wall,
        "solved": int(reference["success"].sum()), "load": load()}
    print(json.dumps({"one_process": modes["one_process"]}), flush=True)
    for mode in args.modes.split(","):
        n_workers = int(mode.split("_")[1])
        t = time.perf_counter()
        with lc.connect(f"local:{n_workers}", pin=not mode.endswith("unpinned"), cache_dir=args.cache_dir) as cluster:
            startup = time.perf_counter() - t
            warm = {}
            for address in cluster.client.scheduler_info(n_workers=-1)["workers"]:
                runs = [cluster.client.submit(lc._worker.call, cluster.setup, _timed_chunk, warm_x0, {},
                                              workers=[address], pure=False).result() for _ in range(2)]
                warm[address] = {"first_chunk_s": runs[0][0], "second_chunk_s": runs[1][0],
                                 "compile_s": runs[0][0] - runs[1][0], "cores": runs[0][2]}
            t = time.perf_counter()
            lc.generate_dataset(work / mode, args.n_paths, seed=args.seed, chunk_size=args.chunk_size,
                                cluster=cluster, progress=False)
            wall = time.perf_counter() - t
        data = load_dataset(work / mode)
        modes[mode] = {"startup_s": startup, "workers": list(warm.values()), "wall_s": wall,
                       "paths_per_s": args.n_paths / wall,
                       "ratio_to_one_process": args.n_paths / wall / modes["one_process"]["paths_per_s"],
                       "solved": int(data["success"].sum()), "load": load(), **_compare(data, reference)}
        print(json.dumps({mode: modes[mode]}), flush=True)
        shutil.rmtree(work / mode)
    shutil.rmtree(work / "one_process")
    return modes


def paths(args) -> dict:
    """`--rounds` rounds of one process, then each cluster mode (alternated, so that a change of
    the machine's load shows in every mode); per mode the best round's paths per second too."""
    import jax
    import numpy as np

    from landing_jax.data import sample_dataset_x0

    work = Path(tempfile.mkdtemp(prefix="bench_cluster_"))
    out = {"n_paths": args.n_paths, "chunk_size": args.chunk_size, "seed": args.seed, "cache_dir": args.cache_dir,
           "load_before": load(), "rounds": []}
    warm_x0 = sample_dataset_x0(args.chunk_size, args.seed + 1)
    try:
        for _ in range(args.rounds):
            out["rounds"].append(_one_round(args, work, warm_x0))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    best = {mode: max(r[mode]["paths_per_s"] for r in out["rounds"]) for mode in out["rounds"][0]}
    out["best_paths_per_s"] = best
    out["best_ratio_to_one_process"] = {mode: v / best["one_process"] for mode, v in best.items()}
    out["load_after"] = load()
    out["jax"] = jax.__version__
    out["numpy"] = np.__version__
    return out


# ----------------------------------------------------------------------------------------------
# overhead: the engine's cost per chunk


def _instant_solve(x0, n_times=100):
    """A stand-in for `landing_jax.solve` that costs nothing: the fields of a solution of the
    real size (n_times samples per path), all rows successful."""
    import numpy as np

    from landing_jax import LandingSolution

    b = x0.shape[0]
    t = np.linspace(0.0, 1.0, n_times)[None].repeat(b, 0) * 20.0
    z = np.zeros((b, n_times, 12))
    u = np.zeros((b, n_times, 4))
    return LandingSolution(x0=x0, success=np.ones(b, bool), status=np.zeros(b, int), tf=np.full(b, 20.0),
                           cost=np.ones(b), t=t, x=z, lam=z + 1.0, u=u, thrust=u, cost_to_go=t.copy(),
                           in_initial_set=np.ones(b, bool), error=np.zeros(b), iterations=np.ones(b, int),
                           homotopy_steps=np.ones(b, int), candidate=np.zeros(b, int))


def overhead(args) -> dict:
    from landing_jax import cluster as lc
    from landing_jax.data import generate_dataset

    work = Path(tempfile.mkdtemp(prefix="bench_cluster_overhead_"))
    n_paths = args.n_chunks * args.chunk_size
    out = {"n_chunks": args.n_chunks, "chunk_size": args.chunk_size, "load_before": load()}
    try:
        cpu, t = cpu_seconds(), time.perf_counter()
        generate_dataset(work / "one", n_paths, chunk_size=args.chunk_size, solve_fn=_instant_solve, progress=False)
        wall = time.perf_counter() - t
        out["one_process"] = {"wall_s": wall, "s_per_chunk": wall / args.n_chunks,
                              "cpu_s_per_chunk": (cpu_seconds() - cpu) / args.n_chunks}
        t = time.perf_counter()
        with lc.connect("local:2") as cluster:
            out["startup_s"] = time.perf_counter() - t
            # one small dataset first: the workers import landing_jax on their first task
            lc.generate_dataset(work / "warm", 2 * args.chunk_size, chunk_size=args.chunk_size, cluster=cluster,
                                solve_fn=_instant_solve, progress=False)
            cpu, t = cpu_seconds(), time.perf_counter()
            lc.generate_dataset(work / "cluster", n_paths, chunk_size=args.chunk_size, cluster=cluster,
                                solve_fn=_instant_solve, progress=False)
            wall = time.perf_counter() - t
        out["cluster_2"] = {"wall_s": wall, "s_per_chunk": wall / args.n_chunks,
                            "overhead_s_per_chunk": 2 * wall / args.n_chunks,
                            "driver_cpu_s_per_chunk": (cpu_seconds() - cpu) / args.n_chunks}
        out["chunk_bytes"] = (work / "cluster" / "chunk_00000.npz").stat().st_size
    finally:
        shutil.rmtree(work, ignore_errors=True)
    out["load_after"] = load()
    return out


# ----------------------------------------------------------------------------------------------
# identity: the shipped solve in both


def identity(args) -> dict:
    from landing_jax import cluster as lc
    from landing_jax.data import generate_dataset, load_dataset

    work = Path(tempfile.mkdtemp(prefix="bench_cluster_identity_"))
    kwargs = dict(seed=args.seed, chunk_size=args.chunk_size, progress=False, solve_kwargs=None)
    out = {"n_paths": args.n_paths, "load_before": load()}
    try:
        t = time.perf_counter()
        generate_dataset(work / "one", args.n_paths, **kwargs)
        out["one_process_s"] = time.perf_counter() - t
        t = time.perf_counter()
        lc.generate_dataset(work / "cluster", args.n_paths, cluster="local:2", **kwargs)
        out["cluster_2_s"] = time.perf_counter() - t
        out.update(_compare(load_dataset(work / "cluster"), load_dataset(work / "one")))
        out["manifests_equal"] = (work / "one" / "manifest.json").read_text() == (
            work / "cluster" / "manifest.json").read_text()
    finally:
        shutil.rmtree(work, ignore_errors=True)
    out["load_after"] = load()
    return out


# ----------------------------------------------------------------------------------------------
# engines: Ray against Dask distributed


def _noop(i):
    return i


def _payload(i):
    import numpy as np

    return np.full((32, 100, 34), float(i))  # about one dataset chunk: 870 kB


def _sleeper(i, seconds, marker_dir):
    """Leave a file saying which process runs item i, then sleep."""
    Path(marker_dir, f"{i}.{os.getpid()}").touch()
    time.sleep(seconds)
    return i, os.getpid()


def _tree_rss_mb(pid: int) -> float:
    """Resident memory of pid and all its descendants, MB (from /proc)."""
    children = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    children.setdefault(int(f.read().rsplit(")", 1)[1].split()[1]), []).append(int(entry))
            except OSError:
                pass
    total, todo = 0, [pid]
    while todo:
        p = todo.pop()
        todo += children.get(p, [])
        try:
            with open(f"/proc/{p}/statm") as f:
                total += int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
        except OSError:
            pass
    return total / 2**20


def _engine_measure(submit, gather, workers_back) -> dict:
    out = {}
    t = time.perf_counter()
    for i in range(100):
        assert gather([submit(_noop, i)]) == [i]
    out["round_trip_ms"] = 1e3 * (time.perf_counter() - t) / 100
    t = time.perf_counter()
    assert gather([submit(_noop, i) for i in range(1000)]) == list(range(1000))
    out["ms_per_task_1000_at_once"] = 1e3 * (time.perf_counter() - t) / 1000
    t = time.perf_counter()
    results = gather([submit(_payload, i) for i in range(50)])
    assert all(float(r[0, 0, 0]) == i for i, r in enumerate(results))
    out["ms_per_chunk_sized_result"] = 1e3 * (time.perf_counter() - t) / 50
    out["rss_mb"] = _tree_rss_mb(os.getpid())
    # 4 tasks of 3 s on 2 workers; SIGKILL the process running task 0 one second into it
    marker = tempfile.mkdtemp()
    futures = [submit(_sleeper, i, 3.0, marker) for i in range(4)]
    while not any(n.startswith("0.") for n in os.listdir(marker)):
        time.sleep(0.01)
    time.sleep(1.0)
    victim = int(next(n for n in os.listdir(marker) if n.startswith("0.")).split(".")[1])
    os.kill(victim, signal.SIGKILL)
    t = time.perf_counter()
    try:
        results = gather(futures)
        out["killed_all_results_back"] = sorted(r[0] for r in results) == [0, 1, 2, 3]
        out["killed_task_rerun_elsewhere"] = results[0][1] != victim
    except Exception as e:  # noqa: BLE001 - the engine's failure is the measurement
        out["killed_all_results_back"] = f"{type(e).__name__}: {e}"
    out["killed_done_after_s"] = time.perf_counter() - t  # the 4 tasks need >= 5 s after the kill
    out["killed_runs_of_task_0"] = sum(n.startswith("0.") for n in os.listdir(marker))
    shutil.rmtree(marker, ignore_errors=True)
    out["workers_after_kill"] = workers_back()
    return out


def engines(args) -> dict:
    out = {"engine": args.engine, "load_before": load()}
    if args.engine == "dask":
        import distributed

        t = time.perf_counter()
        cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                           dashboard_address=None, silence_logs=40)
        client = distributed.Client(cluster)
        client.wait_for_workers(2)
        assert client.submit(_noop, 1).result() == 1
        out["startup_s"] = time.perf_counter() - t
        out["version"] = distributed.__version__

        def back():
            deadline = time.monotonic() + 60
            while len(client.scheduler_info(n_workers=-1)["workers"]) < 2 and time.monotonic() < deadline:
                time.sleep(0.05)
            return len(client.scheduler_info(n_workers=-1)["workers"])

        out.update(_engine_measure(lambda fn, *a: client.submit(fn, *a, pure=False), client.gather, back))
        t = time.perf_counter()
        client.close()
        cluster.close()
        out["shutdown_s"] = time.perf_counter() - t
    else:
        import ray

        t = time.perf_counter()
        ray.init(num_cpus=2, include_dashboard=False, logging_level="ERROR", log_to_driver=False,
                 _node_ip_address="127.0.0.1")
        remotes = {}

        def submit(fn, *a):
            if fn not in remotes:
                remotes[fn] = ray.remote(max_retries=3, num_cpus=1)(fn)
            return remotes[fn].remote(*a)

        assert ray.get(submit(_noop, 1)) == 1
        out["startup_s"] = time.perf_counter() - t
        out["version"] = ray.__version__

        def back():  # ray starts worker processes on demand: two tasks at once run in two
            marker = tempfile.mkdtemp()
            return len({p for _, p in ray.get([submit(_sleeper, 100 + i, 0.5, marker) for i in range(2)])})

        out.update(_engine_measure(submit, ray.get, back))
        t = time.perf_counter()
        ray.shutdown()
        out["shutdown_s"] = time.perf_counter() - t
    out["load_after"] = load()
    return out


# ----------------------------------------------------------------------------------------------
# model: what N machines would take, from the measurements above


def model(args) -> dict:
    """The cost model of docs/cluster.md, from the JSON of `paths` and `overhead`.

    N hosts like this one, w = `--workers-per-host` one-core workers each, P = `--total-paths`
    paths in chunks of c: T(N) = S + C + ceil(P / c / (N w)) t while the driver keeps up, where
    t is a worker's seconds per chunk, all included (from the best `cluster_2` round: wall x 2 /
    chunks; of it, o is the engine's overhead, `overhead`), d the driver's CPU seconds per chunk
    (`overhead`), S the start-up and C the first chunk's extra time (program loading). The
    driver handles at most 1 / d chunks a second: past N* = t / (w d) hosts the time is
    P / c x d, whatever N."""
    import math

    runs = json.loads(Path(args.paths_json).read_text())
    over = json.loads(Path(args.overhead_json).read_text())
    c = runs["chunk_size"]
    best = max((r for r in runs["rounds"]), key=lambda r: r["cluster_2"]["paths_per_s"])["cluster_2"]
    t = 2 * best["wall_s"] / math.ceil(runs["n_paths"] / c)
    o = over["cluster_2"]["overhead_s_per_chunk"]  # part of t
    d = over["cluster_2"]["driver_cpu_s_per_chunk"]
    startup = best["startup_s"]
    first = max(w["compile_s"] for w in best["workers"])
    w = args.workers_per_host
    chunks = math.ceil(args.total_paths / c)
    n_star = t / (w * d)
    out = {"chunk_size": c, "t_s_per_chunk": t, "o_s_per_chunk": o, "d_s_per_chunk": d, "startup_s": startup,
           "first_chunk_extra_s": first, "workers_per_host": w, "total_paths": args.total_paths,
           "driver_limit_hosts": n_star, "driver_limit_paths_per_s": c / d, "hosts": {}}
    for n in (1, 10, 100, 1000):
        compute = math.ceil(chunks / (n * w)) * t
        driver = chunks * d
        out["hosts"][n] = {"seconds": startup + first + max(compute, driver), "driver_bound": driver > compute,
                           "paths_per_s": args.total_paths / max(compute, driver)}
    return out


# ----------------------------------------------------------------------------------------------


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("command", nargs="?", default="paths",
                        choices=("paths", "overhead", "identity", "engines", "model"))
    parser.add_argument("--n-paths", type=int, default=512)
    parser.add_argument("--chunk-size", type=int, default=32)
    parser.add_argument("--seed", type=int, default=2611, help="the benchmark's own seed (default 2611)")
    parser.add_argument("--modes", default="cluster_1,cluster_2,cluster_2_unpinned")
    parser.add_argument("--rounds", type=int, default=1, help="paths: rounds of all modes, alternated")
    parser.add_argument("--n-chunks", type=int, default=128, help="overhead: chunks")
    parser.add_argument("--engine", default="dask", choices=("dask", "ray"))
    parser.add_argument("--cache-dir", default=os.path.expanduser("~/.cache/landing_jax_helper"),
                        help="the persistent compilation cache (this process and the workers)")
    parser.add_argument("--paths-json", default="results/bench_cluster_paths.json", help="model: `paths` output")
    parser.add_argument("--overhead-json", default="results/bench_cluster_overhead.json",
                        help="model: `overhead` output")
    parser.add_argument("--total-paths", type=int, default=1_000_000, help="model: paths to make")
    parser.add_argument("--workers-per-host", type=int, default=2, help="model: one-core workers per host")
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    if args.command not in ("engines", "model"):
        import jax

        jax.config.update("jax_enable_x64", True)
        jax.config.update("jax_compilation_cache_dir", args.cache_dir)
    commands = {"paths": paths, "overhead": overhead, "identity": identity, "engines": engines, "model": model}
    result = commands[args.command](args)
    result["command"] = " ".join(["python", *sys.argv])
    out = Path(args.out or f"results/bench_cluster_{args.command}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
