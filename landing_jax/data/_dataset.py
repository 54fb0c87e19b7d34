"""Generate, store and load the dataset of optimal landings (value, costate and time-to-go).

The paper's dataset: `n_paths` initial states drawn uniformly from the initial set S0 (seeded,
`landing_jax.models.sample_initial_states(jax.random.key(seed), n_paths)`), each solved to
optimality; every successful path is sampled at M times uniform in [0, t_f] (M = 100 by default,
the solver's `n_times`), each sample labelled with its remaining optimal time, its value
V(x) = optimal cost-to-go and its costate lambda = dV/dx. 300 paths give 30,000 pairs.

Generation is done in chunks and is resumable: a killed or crashed run is restarted by calling
`generate_dataset` again with the same arguments; finished chunks are kept, only missing or
corrupt ones are solved again, and the result is identical to an uninterrupted run. One writer
per directory at a time.

**On-disk format** (format version 1), in `out_dir`:

- `manifest.json`: `{"format_version": 1, "n_paths", "seed", "chunk_size", "n_chunks",
  "sampler", "solve_fn", "options"}`; `options` are the `solve_kwargs` (as JSON), `solve_fn` is
  the name of the solve function (for information only).
- `chunk_00000.npz`, `chunk_00001.npz`, ...: chunk `c` holds paths `c * chunk_size` to
  `min((c + 1) * chunk_size, n_paths) - 1`, P paths, sampled on M times. Keys:

  | key            | shape     | dtype   | meaning                                              |
  |----------------|-----------|---------|------------------------------------------------------|
  | format_version | ()        | int64   | 1                                                    |
  | chunk_index    | ()        | int64   | c                                                    |
  | seed           | ()        | int64   | the dataset seed                                     |
  | n_paths        | ()        | int64   | paths in the whole dataset                           |
  | chunk_size     | ()        | int64   | paths per chunk (the last chunk may hold fewer)      |
  | x0             | (P, 12)   | float64 | initial states                                       |
  | success        | (P,)      | bool    | whether the path is a verified optimal landing       |
  | status         | (P,)      | int64   | `landing_jax.Status` code (0 = success)              |
  | tf             | (P,)      | float64 | optimal final time [s]                               |
  | cost           | (P,)      | float64 | optimal cost = V(x0)                                 |
  | t              | (P, M)    | float64 | sample times, uniform in [0, tf] [s]                 |
  | x              | (P, M, 12)| float64 | states                                               |
  | lam            | (P, M, 12)| float64 | costates lambda = dV/dx                              |
  | u              | (P, M, 4) | float64 | controls (T [N], tau_x, tau_y, tau_z [N m])          |
  | cost_to_go     | (P, M)    | float64 | value V(x(t)), the remaining optimal cost            |

  and, when the solve function returns them: `thrust` (P, M, 4) rotor thrusts [N], `error`
  (P,) collocation error estimate, `iterations`, `homotopy_steps`, `candidate` (P,) int64.
  Failed paths are kept (so failure rates can be studied from `status`), but their `tf`,
  `cost` and trajectories are NaN; they never enter the training pairs.

States are x = (x, y, z [m], vx, vy, vz [m/s] body frame, phi, theta, psi [rad],
p, q, r [rad/s] body rates), see `landing_jax.models.quadrotor`. The value is in the units of
the objective, the integral of 1 + |u - u_d|^2 dt.

Training pairs (`training_pairs`, `export_pairs`): `x` (K, 12), `time_to_go` (K,) = tf - t [s],
`value` (K,), `costate` (K, 12), `control` (K, 4), `path` (K,) the index of the path (row of
`load_dataset`) each pair comes from; K = M x (number of successful paths). An exported file
is loaded with one line: `pairs = np.load("pairs.npz")`, then `pairs["x"]`, `pairs["value"]`...
"""

from __future__ import annotations

import json
import operator
import os
import re
import tempfile
import warnings
import zipfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from jaxtyping import Bool, Float, Int

from ..pipeline import solve

FORMAT_VERSION = 1
MANIFEST_NAME = "manifest.json"
_CHUNK_PATTERN = "chunk_{:05d}.npz"
_TEMP_RE = re.compile(r"^\.(chunk_\d{5}\.npz|manifest\.json)\..+\.tmp$")

_META_KEYS = ("format_version", "chunk_index", "seed", "n_paths", "chunk_size")
_PATH_KEYS = ("x0", "success", "status", "tf", "cost")
_TRAJECTORY_KEYS = ("t", "x", "lam", "u", "cost_to_go")
_OPTIONAL_TRAJECTORY_KEYS = ("thrust",)
_OPTIONAL_PATH_KEYS = ("error", "iterations", "homotopy_steps", "candidate")
_INT_KEYS = ("status", "iterations", "homotopy_steps", "candidate")
#: Keys that are NaN on failed rows.
_NAN_WHEN_FAILED = ("tf", "cost") + _TRAJECTORY_KEYS + _OPTIONAL_TRAJECTORY_KEYS
#: Trailing shape of each per-path array (M is the number of sample times).
_TRAILING_SHAPES = {
    "x0": (12,),
    "success": (),
    "status": (),
    "tf": (),
    "cost": (),
    "t": ("M",),
    "x": ("M", 12),
    "lam": ("M", 12),
    "u": ("M", 4),
    "cost_to_go": ("M",),
    "thrust": ("M", 4),
    "error": (),
    "iterations": (),
    "homotopy_steps": (),
    "candidate": (),
}

SolveFn = Callable[..., Any]


class DatasetWarning(UserWarning):
    """A dataset file was found corrupt or inconsistent and is being made again."""


class _ChunkError(Exception):
    """A chunk file that cannot be used (unreadable, truncated or inconsistent)."""


# ------------------------------------------------------------------ small helpers


def chunk_path(out_dir: str | os.PathLike, index: int) -> Path:
    """Return the path of chunk `index` in `out_dir`."""
    return Path(out_dir) / _CHUNK_PATTERN.format(index)


def _n_chunks(n_paths: int, chunk_size: int) -> int:
    return -(-n_paths // chunk_size)


def _chunk_bounds(index: int, n_paths: int, chunk_size: int) -> tuple[int, int]:
    start = index * chunk_size
    return start, min(start + chunk_size, n_paths)


def _fsync_dir(directory: Path) -> None:
    """Make a rename in `directory` durable (a no-op where directories cannot be opened)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _atomic_write(path: Path, write: Callable[[Any], None]) -> None:
    """Write `path` atomically: `write(file)` into a temp file beside it, fsync, os.replace."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    _fsync_dir(path.parent)


def _atomic_savez(path: Path, arrays: Mapping[str, np.ndarray]) -> None:
    _atomic_write(path, lambda f: np.savez(f, **arrays))


def _atomic_write_json(path: Path, obj: Mapping[str, Any]) -> None:
    text = json.dumps(obj, indent=2, sort_keys=True) + "\n"
    _atomic_write(path, lambda f: f.write(text.encode()))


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


# ------------------------------------------------------------------ initial states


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


# ------------------------------------------------------------------ chunks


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


def _check_shapes(arrays: Mapping[str, np.ndarray], n: int, where: str) -> int:
    """Check each per-path array has n rows and the documented trailing shape; return M."""
    m = None
    for key, array in arrays.items():
        if key not in _TRAILING_SHAPES:
            continue
        expected = _TRAILING_SHAPES[key]
        if array.ndim != 1 + len(expected) or array.shape[0] != n:
            raise ValueError(f"{where}: {key!r} has shape {array.shape}, expected ({n}, ...)")
        for size, want in zip(array.shape[1:], expected):
            if want == "M":
                if m is None:
                    m = size
                elif size != m:
                    raise ValueError(f"{where}: {key!r} has {size} sample times, others {m}")
            elif size != want:
                raise ValueError(f"{where}: {key!r} has shape {array.shape}, expected {expected}")
    if m is None or m < 1:
        raise ValueError(f"{where}: no sample times")
    return m


def _read_chunk(path: Path) -> dict[str, np.ndarray]:
    """Read every array of a chunk file (so that truncation and bad CRCs are caught)."""
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {key: np.asarray(data[key]) for key in data.files}
    except FileNotFoundError:
        raise
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, RuntimeError) as err:
        raise _ChunkError(f"cannot read {path}: {type(err).__name__}: {err}") from None
    missing = [k for k in _META_KEYS + _PATH_KEYS + _TRAJECTORY_KEYS if k not in arrays]
    if missing:
        raise _ChunkError(f"{path} lacks the arrays {missing}")
    if int(arrays["format_version"]) != FORMAT_VERSION:
        raise _ChunkError(
            f"{path} has format version {int(arrays['format_version'])}, expected {FORMAT_VERSION}"
        )
    try:
        _check_shapes(arrays, arrays["x0"].shape[0] if arrays["x0"].ndim else -1, where=str(path))
    except ValueError as err:
        raise _ChunkError(str(err)) from None
    return arrays


def _check_chunk(
    arrays: Mapping[str, np.ndarray],
    path: Path,
    index: int,
    seed: int,
    n_paths: int,
    chunk_size: int,
    x0: np.ndarray | None = None,
) -> None:
    """Raise _ChunkError unless the chunk belongs at `index` of this dataset."""
    for key, want in (
        ("chunk_index", index),
        ("seed", seed),
        ("n_paths", n_paths),
        ("chunk_size", chunk_size),
    ):
        if int(arrays[key]) != want:
            raise _ChunkError(f"{path} has {key} = {int(arrays[key])}, expected {want}")
    start, stop = _chunk_bounds(index, n_paths, chunk_size)
    if arrays["x0"].shape[0] != stop - start:
        raise _ChunkError(f"{path} holds {arrays['x0'].shape[0]} paths, expected {stop - start}")
    if x0 is not None and not np.allclose(arrays["x0"], x0, rtol=1e-12, atol=1e-12):
        raise _ChunkError(f"{path} was made from other initial states than seed {seed} gives")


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


# ------------------------------------------------------------------ manifest


def _read_manifest(out_dir: Path) -> dict[str, Any] | None:
    path = out_dir / MANIFEST_NAME
    if not path.exists():
        return None
    try:
        manifest = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise ValueError(f"cannot read the dataset manifest {path}: {err}") from None
    if not isinstance(manifest, dict):
        raise ValueError(f"the dataset manifest {path} is not a JSON object")
    missing = [
        k for k in ("format_version", "n_paths", "seed", "chunk_size") if k not in manifest
    ]
    if missing:
        raise ValueError(f"the dataset manifest {path} lacks {missing}")
    if manifest["format_version"] != FORMAT_VERSION:
        raise ValueError(
            f"{path}: dataset format version {manifest['format_version']} is not supported "
            f"(this landing_jax writes and reads version {FORMAT_VERSION})"
        )
    return manifest


# ------------------------------------------------------------------ public API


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
    n_paths, seed, chunk_size or solve_kwargs. See the module docstring for the format.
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


def load_dataset(
    out_dir: str | os.PathLike, *, allow_partial: bool = False
) -> dict[str, np.ndarray]:
    """Load a dataset written by `generate_dataset`: the chunks' per-path arrays concatenated in
    order, keys and shapes as in the module docstring with P = n_paths (x0 (N, 12), success (N,),
    status (N,), tf, cost (N,), t (N, M), x, lam (N, M, 12), u (N, M, 4), cost_to_go (N, M), ...).

    Raises ValueError naming the file for a corrupt, truncated or inconsistent chunk, and for
    missing chunks unless `allow_partial` (then only the chunks on disk are loaded, in order,
    and rows are no longer global path indices; `path_index` (N,) gives them).
    """
    out_dir = Path(out_dir)
    manifest = _read_manifest(out_dir)
    if manifest is None:
        raise ValueError(f"{out_dir} holds no dataset ({MANIFEST_NAME} not found)")
    n_paths, seed, chunk_size = manifest["n_paths"], manifest["seed"], manifest["chunk_size"]
    n_chunks = _n_chunks(n_paths, chunk_size)
    chunks, indices, missing = [], [], []
    for index in range(n_chunks):
        path = chunk_path(out_dir, index)
        if not path.exists():
            missing.append(path.name)
            continue
        try:
            arrays = _read_chunk(path)
            _check_chunk(arrays, path, index, seed, n_paths, chunk_size)
        except _ChunkError as err:
            raise ValueError(
                f"corrupt dataset chunk {path}: {err}; run generate_dataset again to re-make it"
            ) from None
        chunks.append(arrays)
        start, stop = _chunk_bounds(index, n_paths, chunk_size)
        indices.append(np.arange(start, stop, dtype=np.int64))
    if missing and not allow_partial:
        shown = ", ".join(missing[:5]) + (", ..." if len(missing) > 5 else "")
        raise ValueError(
            f"{out_dir}: dataset incomplete, {len(missing)} of {n_chunks} chunks missing "
            f"({shown}); run generate_dataset again to finish it, or pass allow_partial=True"
        )
    if not chunks:
        raise ValueError(f"{out_dir}: no chunk of the dataset is on disk")
    keys = [k for k in chunks[0] if k not in _META_KEYS]
    for arrays, index in zip(chunks, indices):
        if sorted(k for k in arrays if k not in _META_KEYS) != sorted(keys):
            raise ValueError(f"{out_dir}: chunks hold different arrays")
    try:
        data = {key: np.concatenate([c[key] for c in chunks], axis=0) for key in keys}
    except ValueError as err:
        raise ValueError(f"{out_dir}: chunks have inconsistent shapes ({err})") from None
    data["path_index"] = np.concatenate(indices)
    return data


def training_pairs(data: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Return the (state, label) pairs of the successful paths of `data` (from `load_dataset`).

    Keys: `x` (K, 12) states, `time_to_go` (K,) remaining optimal time tf - t [s], `value` (K,)
    cost-to-go V(x), `costate` (K, 12) lambda = dV/dx, `control` (K, 4) optimal control, and
    `path` (K,) int64 index of the path each pair comes from (the dataset's path index). Pairs
    are ordered by path, then time; K = M x (number of successful paths). A path enters only if
    `success` is True and all its values are finite.
    """
    success: Bool[np.ndarray, " N"] = np.asarray(data["success"], dtype=bool)
    n = success.shape[0]
    usable = success.copy()
    for key in ("tf", "t", "x", "lam", "cost_to_go", "u"):
        usable &= np.isfinite(np.asarray(data[key])).reshape(n, -1).all(axis=1)
    rows = np.flatnonzero(usable)
    t: Float[np.ndarray, "N M"] = np.asarray(data["t"], dtype=np.float64)
    m = t.shape[1]
    path_index: Int[np.ndarray, " N"] = np.asarray(
        data.get("path_index", np.arange(n)), dtype=np.int64
    )
    tf = np.asarray(data["tf"], dtype=np.float64)
    time_to_go = np.maximum(tf[rows, None] - t[rows], 0.0)
    return {
        "x": np.asarray(data["x"], dtype=np.float64)[rows].reshape(-1, 12),
        "time_to_go": time_to_go.reshape(-1),
        "value": np.asarray(data["cost_to_go"], dtype=np.float64)[rows].reshape(-1),
        "costate": np.asarray(data["lam"], dtype=np.float64)[rows].reshape(-1, 12),
        "control": np.asarray(data["u"], dtype=np.float64)[rows].reshape(-1, 4),
        "path": np.repeat(path_index[rows], m),
    }


def export_pairs(out_dir: str | os.PathLike, path: str | os.PathLike | None = None) -> Path:
    """Write the training pairs of the dataset in `out_dir` to ONE .npz file, atomically, and
    return its path (default `out_dir / "pairs.npz"`). Load with `np.load(path)`: keys as in
    `training_pairs`, plus the scalars `seed`, `n_paths`, `n_success` and `format_version`.
    """
    out_dir = Path(out_dir)
    path = out_dir / "pairs.npz" if path is None else Path(path)
    data = load_dataset(out_dir)
    manifest = _read_manifest(out_dir) or {}
    pairs = training_pairs(data)
    meta = {
        "format_version": FORMAT_VERSION,
        "seed": manifest.get("seed", -1),
        "n_paths": data["success"].shape[0],
        "n_success": np.unique(pairs["path"]).size,
    }
    out = {**pairs, **{k: np.asarray(v, dtype=np.int64) for k, v in meta.items()}}
    path.parent.mkdir(parents=True, exist_ok=True)
    _atomic_savez(path, out)
    return path
