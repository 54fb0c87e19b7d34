"""Generate the dataset of optimal landings (the format: `landing_jax.data._format`).

Generation is done in chunks and is resumable: a killed or crashed run is restarted by calling
`generate_dataset` again with the same arguments; finished chunks are kept, only missing or
corrupt ones are solved again, and the result is identical to an uninterrupted run. One writer
per directory at a time.
"""

from __future__ import annotations

import operator
import os
import warnings
from collections.abc import Callable, Mapping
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
    n_paths, seed, chunk_size or solve_kwargs. See `landing_jax.data._format` for the format.
    """
    n_paths = _check_int("n_paths", n_paths, 1)
    seed = _check_int("seed", seed, 0)
    chunk_size = _check_int("chunk_size", chunk_size, 1)
    solve_kwargs = dict(solve_kwargs or {})
    if solve_fn is None:
        solve_fn = solve

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    n_chunks = _n_chunks(n_paths, chunk_size)
    manifest = {
        "format_version": FORMAT_VERSION,
        "n_paths": n_paths,
        "seed": seed,
        "chunk_size": chunk_size,
        "n_chunks": n_chunks,
        "sampler": "landing_jax.models.quadrotor.sample_initial_states"
        "(jax.random.key(seed), n_paths)",
        "solve_fn": _callable_name(solve_fn),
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

    # Temp files left by a killed writer are never valid: remove them.
    for stale in out_dir.iterdir():
        if _TEMP_RE.match(stale.name):
            stale.unlink(missing_ok=True)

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
            warnings.warn(f"{err}; making this chunk again", DatasetWarning, stacklevel=2)
            todo.append(index)
            continue
        n_done_paths += stop - start
        n_success += int(arrays["success"].sum())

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
        for index in todo:
            start, stop = _chunk_bounds(index, n_paths, chunk_size)
            x0 = x0_all[start:stop]
            arrays = _make_chunk(
                out_dir, index, x0, seed, n_paths, chunk_size, solve_fn, solve_kwargs
            )
            n_done_paths += stop - start
            n_success += int(arrays["success"].sum())
            bar.update(stop - start)
            bar.set_postfix(success=f"{n_success}/{n_done_paths}")
    return out_dir
