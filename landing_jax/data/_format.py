"""The on-disk format of the dataset of optimal landings (value, costate and time-to-go).

The paper's dataset: `n_paths` initial states drawn uniformly from the initial set S0 (seeded,
`landing_jax.models.sample_initial_states(jax.random.key(seed), n_paths)`), each solved to
optimality; every successful path is sampled at M times uniform in [0, t_f] (M = 100 by default,
the solver's `n_times`), each sample labelled with its remaining optimal time, its value
V(x) = optimal cost-to-go and its costate lambda = dV/dx. 300 paths give 30,000 pairs.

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
import os
import re
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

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


class DatasetWarning(UserWarning):
    """A dataset file was found corrupt or inconsistent and is being made again."""


class _ChunkError(Exception):
    """A chunk file that cannot be used (unreadable, truncated or inconsistent)."""


def chunk_path(out_dir: str | os.PathLike, index: int) -> Path:
    """Return the path of chunk `index` in `out_dir`."""
    return Path(out_dir) / _CHUNK_PATTERN.format(index)


def _n_chunks(n_paths: int, chunk_size: int) -> int:
    return -(-n_paths // chunk_size)


def _chunk_bounds(index: int, n_paths: int, chunk_size: int) -> tuple[int, int]:
    start = index * chunk_size
    return start, min(start + chunk_size, n_paths)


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
