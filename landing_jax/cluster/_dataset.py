"""The dataset of optimal landings, generated on a cluster: chunks are tasks.

The run is `landing_jax.data.generate_dataset`'s own (`landing_jax.data._generate._generate`):
this process (the driver) takes the directory's writer lock, checks or writes the manifest,
finds the chunks still to make and removes killed writers' temp files; each missing chunk is
one task, which a worker solves and writes atomically itself (`_run_job`, the same function the
single-process run calls), so the data never pass through the driver; a task re-run after its
chunk was written (Dask re-runs a task whose worker died before the driver fetched its result)
finds the chunk valid on disk and keeps it. The directory must be
one that every worker sees at the same path (a shared file system across machines).

A worker that dies mid-chunk leaves at most a temp file; its task runs again on another worker
and writes the chunk whole. Chunk files have fixed names, so a chunk is never duplicated, and
a run interrupted anyhow is resumed by running it again. Each chunk is
`solve_fn(x0_chunk, **solve_kwargs)` for the same rows as in a single-process run, so with a
solve function that gives the same answer for the same rows in every process (the default
does, `_default`), the dataset is byte-identical to one made by
`landing_jax.data.generate_dataset` in this process with the same arguments.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

from ..data._format import _check_chunk, _ChunkError, _read_chunk, chunk_path
from ..data._generate import SolveFn, _callable_name, _check_int, _ChunkDone, _ChunkJob, _generate, _run_job
from ..pipeline import solve
from ._default import default_solve
from ._engine import Cluster
from ._tasks import run_unordered
from ._using import using


def _run_job_once(job: _ChunkJob, solve_fn: SolveFn, solve_kwargs: Mapping[str, Any]) -> _ChunkDone:
    """The task of one chunk: `_run_job`, unless the chunk is already on disk and valid.

    Why: Dask keeps a task's result in its worker's memory until the driver fetches it, and
    re-runs the task when that worker dies in between; the chunk it wrote is then reused, not
    solved again.
    """
    path = chunk_path(job.out_dir, job.index)
    if path.exists():
        try:
            arrays = _read_chunk(path)
            _check_chunk(arrays, path, job.index, job.seed, job.n_paths, job.chunk_size, job.x0)
        except (_ChunkError, OSError):
            pass
        else:
            return _ChunkDone(job.index, len(job.x0), int(arrays["success"].sum()), path.stat().st_size)
    return _run_job(job, solve_fn, solve_kwargs)


def generate_dataset(
    out_dir: str | os.PathLike,
    n_paths: int,
    *,
    cluster: Cluster | str,
    seed: int = 0,
    chunk_size: int = 32,
    solve_fn: SolveFn | None = None,
    progress: bool = True,
    solve_kwargs: Mapping[str, Any] | None = None,
) -> Path:
    """`landing_jax.data.generate_dataset` with its chunks solved and written by the workers of
    `cluster`; the same arguments, files and guarantees (resumable; a second run on the same
    directory raises `DatasetLockedError` and changes nothing).

    **Arguments:**

    - `out_dir`, `n_paths`, `seed`, `chunk_size`, `solve_kwargs`, `progress`: as in
      `landing_jax.data.generate_dataset`. `out_dir` must be at the same path on every worker.
    - `cluster`: a `Cluster`, or a spec for `connect` ("local:N", or a scheduler address),
      connected to for this call only.
    - `solve_fn`: the function each worker solves its chunk with (default `landing_jax.solve`
      with `workers` fixed to this process's default, so that every chunk is split into
      sub-batches as a single-process run here splits it: `_default`); it is pickled to the
      workers, so it must be importable there or picklable by value.

    **Returns:**
    `out_dir`, holding the complete dataset.
    """
    n_paths = _check_int("n_paths", n_paths, 1)
    seed = _check_int("seed", seed, 0)
    chunk_size = _check_int("chunk_size", chunk_size, 1)
    solve_kwargs = dict(solve_kwargs or {})
    # The manifest names the function the user asked for (as a single-process run does).
    solve_name = _callable_name(solve if solve_fn is None else solve_fn)
    solve_fn = default_solve() if solve_fn is None else solve_fn

    with using(cluster) as running:

        def make_chunks(jobs: list[_ChunkJob]) -> Iterator[_ChunkDone]:
            for done in run_unordered(running, _run_job_once, [(job, solve_fn, solve_kwargs) for job in jobs], "chunk"):
                path = chunk_path(out_dir, done.index)
                # The worker wrote the file; this process must see it too (a directory that is
                # not shared between the driver and a remote worker is caught here).
                if not path.exists() or path.stat().st_size != done.n_bytes:
                    raise RuntimeError(f"a worker wrote {path}, but this process does not see it as "
                                       "written: out_dir must be shared by the driver and every worker")
                yield done

        # The workers get the absolute path (their working directory may be another).
        _generate(Path(out_dir).absolute(), n_paths, seed, chunk_size, solve_name, solve_kwargs,
                  progress, make_chunks)
    return Path(out_dir)
