"""Saving and loading feedback controllers, and the shipped ones.

File format (as `landing_jax.tf_predictor`'s): one line of JSON,

    {"format": "landing_jax.controller", "version": 1, "class": ..., "dtype": ...,
     "hyperparameters": {...}}

then the array leaves as written by `eqx.tree_serialise_leaves`. The header is enough to
rebuild the module's skeleton, into which `eqx.tree_deserialise_leaves` reads the leaves.
Two classes are saved: a `LearnedFeedback` and a `ValueFeedback` whose value is a
`ValueNetwork` (the paper's section 5 baseline).
"""

import json
import os
import tempfile
from pathlib import Path
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._serialised import read_leaves, skeleton
from ..models import Quadrotor
from ._lqr import HoverLQR
from ._network import ACTIVATIONS, LearnedFeedback
from ._value_feedback import ValueFeedback, ValueNetwork

FORMAT = "landing_jax.controller"
VERSION = 1
_MAX_HEADER_BYTES = 1 << 16

#: The learned controller shipped in the package (`python -m landing_jax train-controller`).
DEFAULT_CONTROLLER_PATH = Path(__file__).resolve().parent / "default_controller.eqx"
#: The paper's value-network feedback, trained by the same command on its first round's paths.
DEFAULT_VALUE_PATH = Path(__file__).resolve().parent / "default_value_feedback.eqx"

_N_OUTPUTS = {"control": 4, "costate": 12}


def _header(controller) -> dict[str, Any]:
    if isinstance(controller, LearnedFeedback):
        hyper = {"output": controller.output, "width": controller.width, "depth": controller.depth,
                 "activation": controller.activation,
                 "terminal_radii": list(controller.terminal_radii) if controller.terminal is not None else None}
        dtype = controller.feature_mean.dtype
    elif isinstance(controller, ValueFeedback) and isinstance(controller.value, ValueNetwork):
        mlp = controller.value.mlp
        hyper = {"width": mlp.width_size, "depth": mlp.depth, "n_save": controller.n_save}
        dtype = controller.value.x_mean.dtype
    else:
        raise TypeError(f"cannot save {type(controller).__name__}: a LearnedFeedback or a ValueFeedback "
                        "of a ValueNetwork")
    model = controller.model
    hyper["mass"] = float(model.mass)
    hyper["inertia"] = [float(v) for v in np.asarray(model.inertia)]
    return {"format": FORMAT, "version": VERSION, "class": type(controller).__name__,
            "dtype": np.dtype(dtype).name, "hyperparameters": hyper}


def _skeleton(name: str, hyper: dict[str, Any], dtype):
    """A controller of class `name` with the right structure, shapes and dtypes (NumPy zeros,
    its constructors only traced: `landing_jax._serialised`)."""
    return skeleton(lambda: _made(name, hyper, dtype))


def _made(name: str, hyper: dict[str, Any], dtype):
    model = Quadrotor(mass=hyper["mass"], inertia=tuple(hyper["inertia"]))
    key = jax.random.key(0)
    if name == "LearnedFeedback":
        if hyper["activation"] not in ACTIVATIONS or hyper["output"] not in _N_OUTPUTS:
            raise ValueError(f"unknown network settings {hyper}")
        p = _N_OUTPUTS[hyper["output"]]
        mlp = eqx.nn.MLP(11, p, int(hyper["width"]), int(hyper["depth"]),
                         activation=ACTIVATIONS[hyper["activation"]], key=key, dtype=dtype)
        radii = hyper.get("terminal_radii")
        terminal = None if radii is None else HoverLQR(model, jnp.zeros((4, 12), dtype))
        return LearnedFeedback(mlp, jnp.zeros(11, dtype), jnp.ones(11, dtype), jnp.zeros(p, dtype),
                               jnp.ones(p, dtype), model, hyper["output"], int(hyper["width"]),
                               int(hyper["depth"]), hyper["activation"], terminal,
                               (0.0, 0.0) if radii is None else (float(radii[0]), float(radii[1])))
    if name == "ValueFeedback":
        mlp = eqx.nn.MLP(12, "scalar", int(hyper["width"]), int(hyper["depth"]), activation=jnp.tanh,
                         key=key, dtype=dtype)
        net = ValueNetwork(mlp, jnp.zeros(12, dtype), jnp.ones(12, dtype), jnp.zeros((), dtype),
                           jnp.ones((), dtype))
        return ValueFeedback(model, net, n_save=int(hyper["n_save"]))
    raise ValueError(f"unknown controller class {name!r}")


def save_controller(path: str | os.PathLike, controller) -> Path:
    """Write `controller` (a `LearnedFeedback`, or a `ValueFeedback` of a `ValueNetwork`) to
    `path`, atomically (a temporary file in the same folder, then `os.replace`); return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    line = (json.dumps(_header(controller)) + "\n").encode()
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(line)
            eqx.tree_serialise_leaves(f, controller)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def load_controller(path: str | os.PathLike):
    """Return the controller saved by `save_controller` at `path`.

    Raises `FileNotFoundError` if there is no such file, and `ValueError` (naming the file) if it
    is not a complete controller file: corrupt, truncated, or with trailing data.
    """
    path = Path(path)
    with open(path, "rb") as f:
        try:
            line = f.readline(_MAX_HEADER_BYTES)
            if not line.endswith(b"\n"):
                raise ValueError("no header line")
            header = json.loads(line.decode())
            if not isinstance(header, dict) or header.get("format") != FORMAT:
                raise ValueError("not a landing_jax.controller file")
            if header.get("version") != VERSION:
                raise ValueError(f"unsupported version {header.get('version')!r}")
            dtype = jax.dtypes.canonicalize_dtype(np.dtype(header["dtype"]))
            like = _skeleton(header["class"], header["hyperparameters"], dtype)
            controller = read_leaves(f, like)
            if f.read(1):
                raise ValueError("trailing data after the arrays")
        except Exception as e:
            raise ValueError(f"{path}: corrupt or truncated controller file ({type(e).__name__}: {e})") from e
    return controller


def default_controller() -> LearnedFeedback:
    """Return the shipped learned controller (`DEFAULT_CONTROLLER_PATH`)."""
    if not DEFAULT_CONTROLLER_PATH.exists():
        raise FileNotFoundError(f"no shipped controller at {DEFAULT_CONTROLLER_PATH}; make it with "
                                "`python -m landing_jax train-controller`")
    return load_controller(DEFAULT_CONTROLLER_PATH)


def default_value_feedback() -> ValueFeedback:
    """Return the shipped value-network feedback, the paper's section 5 (`DEFAULT_VALUE_PATH`)."""
    if not DEFAULT_VALUE_PATH.exists():
        raise FileNotFoundError(f"no shipped value feedback at {DEFAULT_VALUE_PATH}; make it with "
                                "`python -m landing_jax train-controller`")
    return load_controller(DEFAULT_VALUE_PATH)
