"""Saving and loading t_f predictors, and the shipped default predictor.

File format (as in the equinox serialisation example with hyperparameters): one line of JSON,

    {"format": "landing_jax.tf_predictor", "version": 1, "class": ..., "dtype": ...,
     "hyperparameters": {...}}

then the array leaves as written by `eqx.tree_serialise_leaves`. The header is enough to
rebuild the module's skeleton, into which `eqx.tree_deserialise_leaves` reads the leaves.
"""

import json
import os
import tempfile
import warnings
from pathlib import Path
from typing import Any

import equinox as eqx
import jax
import numpy as np

from .._serialised import read_leaves, skeleton
from ._predictors import (
    AbstractTfPredictor,
    ConstantTfPredictor,
    LinearTfPredictor,
    MLPTfPredictor,
    _dtype_of,
    reference_linear_predictor,
)

FORMAT = "landing_jax.tf_predictor"
VERSION = 1
_MAX_HEADER_BYTES = 1 << 16

#: Where `default_predictor` looks for the shipped network.
DEFAULT_PREDICTOR_PATH = Path(__file__).resolve().parent / "default_tf_mlp.eqx"


def _hyperparameters(predictor: AbstractTfPredictor) -> dict[str, Any]:
    if isinstance(predictor, ConstantTfPredictor):
        return {}
    if isinstance(predictor, LinearTfPredictor):
        return {"feature_names": list(predictor.feature_names)}
    if isinstance(predictor, MLPTfPredictor):
        return {
            "width_size": predictor.width_size,
            "depth": predictor.depth,
            "activation": predictor.activation,
        }
    raise TypeError(f"cannot save {type(predictor).__name__}: not a known t_f predictor")


def _skeleton(name: str, hyperparameters: dict[str, Any], dtype: np.dtype) -> AbstractTfPredictor:
    """Return a predictor of class `name` with the right structure, shapes and dtypes."""
    if name == "ConstantTfPredictor":
        return ConstantTfPredictor(np.zeros((), dtype))
    if name == "LinearTfPredictor":
        names = tuple(hyperparameters["feature_names"])
        return LinearTfPredictor(np.zeros(len(names), dtype), np.zeros((), dtype), names)
    if name == "MLPTfPredictor":
        return skeleton(lambda: MLPTfPredictor(  # shapes only: `landing_jax._serialised`
            width_size=int(hyperparameters["width_size"]),
            depth=int(hyperparameters["depth"]),
            activation=str(hyperparameters["activation"]),
            dtype=dtype,
            key=jax.random.key(0),
        ))
    raise ValueError(f"unknown predictor class {name!r}")


def save_predictor(path: str | os.PathLike, predictor: AbstractTfPredictor) -> None:
    """Write `predictor` (any of the three predictor classes) to `path`, atomically: to a
    temporary file in the same folder, then `os.replace`d over `path`."""
    path = Path(path)
    header = {
        "format": FORMAT,
        "version": VERSION,
        "class": type(predictor).__name__,
        "dtype": _dtype_of(predictor).name,
        "hyperparameters": _hyperparameters(predictor),
    }
    line = (json.dumps(header) + "\n").encode()
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(line)
            eqx.tree_serialise_leaves(f, predictor)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def load_predictor(path: str | os.PathLike) -> AbstractTfPredictor:
    """Return the predictor saved by `save_predictor` at `path`.

    Raises `FileNotFoundError` if there is no such file, and `ValueError` (naming the file) if
    it is not a complete t_f predictor file: corrupt, truncated, or with trailing data.
    """
    path = Path(path)
    with open(path, "rb") as f:
        try:
            line = f.readline(_MAX_HEADER_BYTES)
            if not line.endswith(b"\n"):
                raise ValueError("no header line")
            header = json.loads(line.decode())
            if not isinstance(header, dict) or header.get("format") != FORMAT:
                raise ValueError("not a landing_jax.tf_predictor file")
            if header.get("version") != VERSION:
                raise ValueError(f"unsupported version {header.get('version')!r}")
            # The file's dtype as JAX holds it now: a float64 file loads as float32 when x64
            # is disabled (without asking JAX for float64, which would warn).
            dtype = jax.dtypes.canonicalize_dtype(np.dtype(header["dtype"]))
            like = _skeleton(header["class"], header["hyperparameters"], dtype)
            predictor = read_leaves(f, like)
            if f.read(1):
                raise ValueError("trailing data after the arrays")
        except Exception as e:
            raise ValueError(
                f"{path}: corrupt or truncated t_f predictor file ({type(e).__name__}: {e})"
            ) from e
    return predictor


def default_predictor() -> AbstractTfPredictor:
    """Return the shipped t_f network (`DEFAULT_PREDICTOR_PATH`, an `MLPTfPredictor`), or, if
    that file is absent, warn and return `reference_linear_predictor()`:
    t_f = 1.395 + 2.697 sqrt(z0) - 0.0252 |p_xy| (rmse 0.85 s over the paper's initial set)."""
    path = Path(DEFAULT_PREDICTOR_PATH)
    if path.exists():
        return load_predictor(path)
    warnings.warn(
        f"no trained t_f network at {path}; falling back to the linear fit "
        "t_f = 1.395 + 2.697 sqrt(z0) - 0.0252 |p_xy| (rmse 0.85 s)",
        stacklevel=2,
    )
    return reference_linear_predictor()
