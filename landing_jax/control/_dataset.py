"""Optimal landings solved from given states, stored in the dataset format of `landing_jax.data`.

`landing_jax.data.generate_dataset` draws its initial states itself (uniformly from S0); the
sampling loop solves states that its closed loops visit. `solve_states` writes those in the same
format (a `manifest.json` and `chunk_{c:05d}.npz` files with the same keys, read by
`landing_jax.data.load_dataset` and `training_pairs`), chunk by chunk and resumably: a finished
chunk is kept, and the states themselves are kept beside them (`x0.npy`), so a restart with other
states is refused. Every chunk is solved as one batch of exactly `chunk_size` rows (the last one
padded by repeating its last state), so that one compiled program serves every chunk.
"""

import json
import os
import tempfile
from pathlib import Path

import numpy as np
from jaxtyping import Float

from ..data import FORMAT_VERSION, chunk_path

#: Per-path arrays of a `LandingSolution` that a chunk keeps (the dataset format's keys).
_KEYS = ("success", "status", "tf", "cost", "t", "x", "lam", "u", "cost_to_go", "thrust", "error",
         "iterations", "homotopy_steps", "candidate")
_NAN_WHEN_FAILED = ("tf", "cost", "t", "x", "lam", "u", "cost_to_go", "thrust")
_INT_KEYS = ("status", "iterations", "homotopy_steps", "candidate")


def _atomic(path: Path, write) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _chunk_arrays(solution, x0: np.ndarray, index: int, seed: int, n_paths: int, chunk_size: int) -> dict:
    rows = x0.shape[0]
    out = {"format_version": FORMAT_VERSION, "chunk_index": index, "seed": seed, "n_paths": n_paths,
           "chunk_size": chunk_size}
    out = {k: np.asarray(v, dtype=np.int64) for k, v in out.items()}
    out["x0"] = x0
    for key in _KEYS:
        value = getattr(solution, key, None)
        if value is None:
            continue
        value = np.asarray(value)[:rows]
        if key == "success":
            value = value.astype(bool)
        elif key in _INT_KEYS:
            value = value.astype(np.int64)
        else:
            value = value.astype(np.float64)
        out[key] = value
    finite = np.ones(rows, bool)
    for key in ("tf", "cost", "t", "x", "lam", "u", "cost_to_go"):
        finite &= np.isfinite(out[key]).reshape(rows, -1).all(axis=1)
    out["success"] = out["success"] & finite
    for key in _NAN_WHEN_FAILED:
        if key in out:
            out[key][~out["success"]] = np.nan
    return out


def solve_states(
    out_dir: str | os.PathLike,
    x0: Float[np.ndarray, "N 12"],
    *,
    seed: int = -1,
    chunk_size: int = 256,
    solve_fn=None,
    progress: bool = True,
    description: str = "",
) -> Path:
    """Solve the optimal landings from every row of x0 into the dataset folder `out_dir`, resumably.

    **Arguments:**
    - `out_dir`: the folder (made if missing). If it holds a dataset of other states, ValueError.
    - `x0` (N, 12): the states.
    - `seed`: recorded in the manifest and chunks (the seed that chose the states; -1 if none).
    - `chunk_size`: rows per solve (one compiled program for all chunks).
    - `solve_fn`: `landing_jax.solve` by default (x0 (chunk_size, 12) -> `LandingSolution`).
    - `progress`: a tqdm bar over the paths.
    - `description`: recorded in the manifest (where the states came from).

    **Returns:** `out_dir`; load it with `landing_jax.data.load_dataset`.
    """
    if solve_fn is None:
        from ..pipeline import solve as solve_fn
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    x0 = np.ascontiguousarray(np.asarray(x0, dtype=np.float64))
    if x0.ndim != 2 or x0.shape[1] != 12 or x0.shape[0] == 0:
        raise ValueError(f"x0 must have shape (N, 12), got {x0.shape}")
    n_paths = x0.shape[0]
    states_file = out_dir / "x0.npy"
    if states_file.exists():
        if not np.array_equal(np.load(states_file), x0, equal_nan=True):
            raise ValueError(f"{out_dir} holds landings solved from other states; use another folder")
    else:
        _atomic(states_file, lambda f: np.save(f, x0))
    n_chunks = -(-n_paths // chunk_size)
    manifest = {"format_version": FORMAT_VERSION, "n_paths": n_paths, "seed": seed, "chunk_size": chunk_size,
                "n_chunks": n_chunks, "sampler": f"given states (x0.npy) {description}".strip(),
                "solve_fn": getattr(solve_fn, "__module__", "?") + "." + getattr(solve_fn, "__qualname__", "?"),
                "options": {}}
    _atomic(out_dir / "manifest.json", lambda f: f.write(json.dumps(manifest, indent=1).encode()))

    from tqdm.auto import tqdm

    todo = [c for c in range(n_chunks) if not chunk_path(out_dir, c).exists()]
    done = n_paths - sum(min((c + 1) * chunk_size, n_paths) - c * chunk_size for c in todo)
    with tqdm(total=n_paths, initial=done, unit="path", desc=f"solve {out_dir.name}", disable=not progress) as bar:
        for c in todo:
            rows = x0[c * chunk_size:(c + 1) * chunk_size]
            padded = np.concatenate([rows, np.repeat(rows[-1:], chunk_size - rows.shape[0], axis=0)])
            solution = solve_fn(padded)
            arrays = _chunk_arrays(solution, rows, c, seed, n_paths, chunk_size)
            _atomic(chunk_path(out_dir, c), lambda f, a=arrays: np.savez(f, **a))
            bar.update(rows.shape[0])
            bar.set_postfix(solved=f"{int(arrays['success'].sum())}/{rows.shape[0]}")
    return out_dir
