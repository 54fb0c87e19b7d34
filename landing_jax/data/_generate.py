"""Generate the dataset of optimal landings (the format: `landing_jax.data._format`).

Generation is done in chunks and is resumable: a killed or crashed run is restarted by calling
`generate_dataset` again with the same arguments; finished chunks are kept, only missing or
corrupt ones are solved again, and the result is identical to an uninterrupted run. One run
per directory at a time (`landing_jax.data._lock`); the chunks of that run may be written by
other processes (`landing_jax.cluster`), the manifest only by the run itself.
"""

from __future__ import annotations

import dataclasses
import operator
import os
import warnings
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from jaxtyping import Float

from ..pipeline import solve
from ._atomic import _atomic_savez, _atomic_write_json
from ._format import (
    _INT_KEYS,
    _NAN_WHEN_FAILED,
    _OPTIONAL_PATH_KEYS,
    _OPTIONAL_TRAJECTORY_KEYS,
    _PATH_KEYS,
    _TEMP_RE,
    _TRAJECTORY_KEYS,
    FORMAT_VERSION,
    MANIFEST_NAME,
    DatasetWarning,
    _check_chunk,
    _check_shapes,
    _chunk_bounds,
    _ChunkError,
    _n_chunks,
    _read_chunk,
    _read_manifest,
    chunk_path,
)
from ._lock import _writer_lock

SolveFn = Callable[..., Any]


def _jsonable(obj: Any) -> Any:
    """A JSON-compatible copy of `obj` (arrays to lists, unknown objects to their repr)."""
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (bool, int, float, str)) or obj is None:
        return obj
    if isinstance(obj, np.generic):
        return obj.item()
    if hasattr(obj, "__array__"):
        return np.asarray(obj).tolist()
    return repr(obj)


def _callable_name(fn: Any) -> str:
    """`module.qualname` of a function, or of the class of a callable object."""
    if not hasattr(fn, "__qualname__"):
        fn = type(fn)
    return f"{getattr(fn, '__module__', '?')}.{fn.__qualname__}"


def _check_int(name: str, value: Any, minimum: int) -> int:
    try:
        value = operator.index(value)
    except TypeError:
        raise TypeError(f"{name} must be an integer, got {value!r}") from None
    if value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")
    return value


def sample_dataset_x0(n_paths: int, seed: int = 0) -> Float[np.ndarray, "n_paths 12"]:
    """Return the n_paths initial states of the dataset with this seed, shape (n_paths, 12).

    They are drawn all at once from `jax.random.key(seed)`, so they do not depend on the
    chunking; chunk c holds rows c * chunk_size onward.
    """
    import jax

    from ..models.quadrotor import sample_initial_states

    n_paths = _check_int("n_paths", n_paths, 1)
    seed = _check_int("seed", seed, 0)
    x0 = np.asarray(sample_initial_states(jax.random.key(seed), n_paths), dtype=np.float64)
    return np.ascontiguousarray(x0)


def _get_field(solution: Any, name: str) -> Any:
    if isinstance(solution, Mapping):
        return solution.get(name)
    return getattr(solution, name, None)


def _solution_to_arrays(solution: Any, x0: np.ndarray) -> dict[str, np.ndarray]:
    """Check a solve result for the P paths of `x0` and return its per-path arrays."""
    n = x0.shape[0]
    arrays: dict[str, np.ndarray] = {}
    for key in _PATH_KEYS[1:] + _TRAJECTORY_KEYS + _OPTIONAL_PATH_KEYS + _OPTIONAL_TRAJECTORY_KEYS:
        value = _get_field(solution, key)
        if value is None:
            if key in _OPTIONAL_PATH_KEYS + _OPTIONAL_TRAJECTORY_KEYS:
                continue
            raise ValueError(f"the solve function's result has no field {key!r}")
        if key == "success":
            arrays[key] = np.asarray(value).astype(bool)
        elif key in _INT_KEYS:
            arrays[key] = np.asarray(value).astype(np.int64)
        else:
            arrays[key] = np.array(value, dtype=np.float64)
    returned_x0 = _get_field(solution, "x0")
    if returned_x0 is not None:
        returned_x0 = np.asarray(returned_x0, dtype=np.float64)
        if returned_x0.shape != x0.shape or not np.allclose(
            returned_x0, x0, rtol=1e-12, atol=1e-12, equal_nan=True
        ):
            raise ValueError("the solve function returned rows for other initial states than given")
    arrays = {"x0": x0, **arrays}
    _check_shapes(arrays, n, where="the solve function's result")
    # Failed rows carry NaN trajectories, whatever the solver left in them.
    failed = ~arrays["success"]
    if failed.any():
        for key in _NAN_WHEN_FAILED:
            if key in arrays:
                arrays[key][failed] = np.nan
    return arrays


def _make_chunk(
    out_dir: Path,
    index: int,
    x0: np.ndarray,
    seed: int,
    n_paths: int,
    chunk_size: int,
    solve_fn: SolveFn,
    solve_kwargs: Mapping[str, Any],
) -> dict[str, np.ndarray]:
    solution = solve_fn(x0, **solve_kwargs)
    arrays = _solution_to_arrays(solution, x0)
    success = arrays["success"]
    finite = np.ones_like(success)
    for key in ("tf", "cost") + _TRAJECTORY_KEYS:
        finite &= np.isfinite(arrays[key]).reshape(len(success), -1).all(axis=1)
    if (success & ~finite).any():
        warnings.warn(
            f"chunk {index}: {int((success & ~finite).sum())} paths marked successful have "
            "non-finite values; they are excluded from the training pairs",
            DatasetWarning,
            stacklevel=3,
        )
    meta = {
        "format_version": FORMAT_VERSION,
        "chunk_index": index,
        "seed": seed,
        "n_paths": n_paths,
        "chunk_size": chunk_size,
    }
    out = {key: np.asarray(value, dtype=np.int64) for key, value in meta.items()}
    out.update(arrays)
    _atomic_savez(chunk_path(out_dir, index), out)
    return out


@dataclasses.dataclass(frozen=True)
class _ChunkJob:
    """Everything a process needs to make chunk `index` of the dataset in `out_dir` (picklable:
    `landing_jax.cluster` sends these to its workers)."""

    out_dir: str
    index: int
    x0: np.ndarray
    seed: int
    n_paths: int
    chunk_size: int


@dataclasses.dataclass(frozen=True)
class _ChunkDone:
    """What the writer of a chunk reports back: its paths, successes, file size and the
    `DatasetWarning` messages it raised (a worker's warnings are re-raised by the driver)."""

    index: int
    n_paths: int
    n_success: int
    n_bytes: int
    warnings: tuple[str, ...] = ()


def _run_job(job: _ChunkJob, solve_fn: SolveFn, solve_kwargs: Mapping[str, Any]) -> _ChunkDone:
    """Solve and write one chunk (atomically); return its `_ChunkDone`."""
    out_dir = Path(job.out_dir)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", DatasetWarning)
        arrays = _make_chunk(out_dir, job.index, job.x0, job.seed, job.n_paths, job.chunk_size,
                             solve_fn, solve_kwargs)
    messages = []
    for w in caught:
        if issubclass(w.category, DatasetWarning):
            messages.append(str(w.message))
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    return _ChunkDone(job.index, len(job.x0), int(arrays["success"].sum()),
                      chunk_path(out_dir, job.index).stat().st_size, tuple(messages))


def _remove_temp_files(out_dir: Path) -> None:
    """Remove the temp files of killed writers (never valid: a finished write renames its own)."""
    for stale in out_dir.iterdir():
        if _TEMP_RE.match(stale.name):
            stale.unlink(missing_ok=True)


def _generate(
    out_dir: Path,
    n_paths: int,
    seed: int,
    chunk_size: int,
    solve_name: str,
    solve_kwargs: dict[str, Any],
    progress: bool,
    make_chunks: Callable[[list[_ChunkJob]], Iterable[_ChunkDone]],
) -> Path:
    """The generation run shared by `generate_dataset` and `landing_jax.cluster`: under the
    writer lock, check or write the manifest, find the chunks still to make, and hand them to
    `make_chunks`, which writes them (in this process or in others) and yields each chunk's
    `_ChunkDone` as it finishes, in any order. Only this process writes the manifest."""
    out_dir.mkdir(parents=True, exist_ok=True)
    with _writer_lock(out_dir):
        n_chunks = _n_chunks(n_paths, chunk_size)
        manifest = {
            "format_version": FORMAT_VERSION,
            "n_paths": n_paths,
            "seed": seed,
            "chunk_size": chunk_size,
            "n_chunks": n_chunks,
            "sampler": "landing_jax.models.quadrotor.sample_initial_states"
            "(jax.random.key(seed), n_paths)",
            "solve_fn": solve_name,
            "options": _jsonable(solve_kwargs),
        }
        existing = _read_manifest(out_dir)
        if existing is not None:
            for key in ("n_paths", "seed", "chunk_size", "options"):
                if existing.get(key) != manifest[key]:
                    raise ValueError(
                        f"{out_dir} holds a dataset made with {key} = {existing.get(key)!r}, not "
                        f"{manifest[key]!r}; resume with the same arguments or use another out_dir"
                    )
        else:
            _atomic_write_json(out_dir / MANIFEST_NAME, manifest)

        _remove_temp_files(out_dir)

        x0_all = sample_dataset_x0(n_paths, seed)
        todo = []
        n_done_paths = n_success = 0
        for index in range(n_chunks):
            start, stop = _chunk_bounds(index, n_paths, chunk_size)
            path = chunk_path(out_dir, index)
            if not path.exists():
                todo.append(index)
                continue
            try:
                arrays = _read_chunk(path)
                _check_chunk(arrays, path, index, seed, n_paths, chunk_size, x0_all[start:stop])
            except _ChunkError as err:
                warnings.warn(f"{err}; making this chunk again", DatasetWarning, stacklevel=3)
                todo.append(index)
                continue
            n_done_paths += stop - start
            n_success += int(arrays["success"].sum())

        jobs = []
        for index in todo:
            start, stop = _chunk_bounds(index, n_paths, chunk_size)
            jobs.append(_ChunkJob(str(out_dir), index, x0_all[start:stop], seed, n_paths, chunk_size))

        from tqdm.auto import tqdm

        with tqdm(
            total=n_paths,
            initial=n_done_paths,
            unit="path",
            desc=f"dataset {out_dir.name}",
            disable=not progress,
        ) as bar:
            if n_done_paths:
                bar.set_postfix(success=f"{n_success}/{n_done_paths}")
            for done in make_chunks(jobs):
                for message in done.warnings:
                    warnings.warn(message, DatasetWarning, stacklevel=3)
                n_done_paths += done.n_paths
                n_success += done.n_success
                bar.update(done.n_paths)
                bar.set_postfix(success=f"{n_success}/{n_done_paths}")
        # Writers killed during this run (other processes) may have left temp files.
        _remove_temp_files(out_dir)
    return out_dir


def generate_dataset(
    out_dir: str | os.PathLike,
    n_paths: int,
    *,
    seed: int = 0,
    chunk_size: int = 32,
    solve_fn: SolveFn | None = None,
    progress: bool = True,
    solve_kwargs: Mapping[str, Any] | None = None,
) -> Path:
    """Solve n_paths random landings and store them in `out_dir`, resumably; return out_dir.

    The initial states are `sample_dataset_x0(n_paths, seed)`, split into chunks of
    `chunk_size` paths; each chunk not already on disk is solved with
    `solve_fn(x0_chunk, **solve_kwargs)` (default `landing_jax.solve`; x0_chunk is a
    (P, 12) float64 array; the result must have the fields of `landing_jax.LandingSolution`)
    and written atomically to `chunk_{c:05d}.npz`. Run it again after an interruption to
    finish: valid chunks are kept, corrupt or mismatched ones are re-made with a
    `DatasetWarning`. Raises ValueError when `out_dir` holds a dataset made with another
    n_paths, seed, chunk_size or solve_kwargs, and `DatasetLockedError` (changing nothing)
    while another run generates into `out_dir`. See `landing_jax.data._format` for the format;
    `landing_jax.cluster.generate_dataset` makes the same dataset on a cluster.
    """
    n_paths = _check_int("n_paths", n_paths, 1)
    seed = _check_int("seed", seed, 0)
    chunk_size = _check_int("chunk_size", chunk_size, 1)
    solve_kwargs = dict(solve_kwargs or {})
    if solve_fn is None:
        solve_fn = solve

    def make_chunks(jobs):
        for job in jobs:
            yield _run_job(job, solve_fn, solve_kwargs)

    return _generate(Path(out_dir), n_paths, seed, chunk_size, _callable_name(solve_fn), solve_kwargs,
                     progress, make_chunks)
