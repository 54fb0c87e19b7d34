"""Load the dataset of optimal landings and make its training pairs (the format: `landing_jax.data._format`)."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from jaxtyping import Bool, Float, Int

from ._atomic import _atomic_savez
from ._format import (
    _META_KEYS,
    FORMAT_VERSION,
    MANIFEST_NAME,
    _check_chunk,
    _chunk_bounds,
    _ChunkError,
    _n_chunks,
    _read_chunk,
    _read_manifest,
    chunk_path,
)


def load_dataset(
    out_dir: str | os.PathLike, *, allow_partial: bool = False
) -> dict[str, np.ndarray]:
    """Load a dataset written by `generate_dataset`: the chunks' per-path arrays concatenated in
    order, keys and shapes as in `landing_jax.data._format` with P = n_paths (x0 (N, 12), success (N,),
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
