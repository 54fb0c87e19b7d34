"""A library of solved landings, and nearest-neighbour warm starts drawn from it.

Every solved landing is an exact extremal of the free-time problem from its initial state.
Turning the Earth axes about the vertical is an exact symmetry of the problem
(`Quadrotor.rotated_about_vertical`), so the library stores each landing turned to initial
yaw 0 ("canonical"), looks neighbours up in canonical coordinates (yaw does not count in the
distance), and turns a neighbour's path to the query's initial yaw before use: it is then an
extremal from a state that differs from x0 only in the yaw-free coordinates, from which the
warm march (`landing_jax.continuation.warm_march`) continues to x0.

Stored in float32 on a coarse uniform mesh (a warm start needs no more; Newton refines it),
and resampled onto the solver's mesh by the cubic Hermite interpolant of the canonical system.
"""

import enum
import os
import zipfile
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from ..bvp import hermite_evaluate
from ..models import Quadrotor
from ..models.quadrotor import INITIAL_SET_BOUNDS
from ..ocp import PontryaginSystem

FORMAT_VERSION = 1

#: Distance weights per state component in canonical coordinates: one over S0's range for
#: position, velocity and attitude, so that each spans about 1 (yaw is 0 in canonical axes;
#: body rates, 0 in S0, weigh as the attitude does).
_RANGES = np.maximum(INITIAL_SET_BOUNDS[:, 1] - INITIAL_SET_BOUNDS[:, 0], 0.0)
DEFAULT_WEIGHTS = np.where(_RANGES > 0, 1.0 / np.where(_RANGES > 0, _RANGES, 1.0), 2.0 / np.pi)
DEFAULT_WEIGHTS[8] = 0.0

_KEYS = ("format_version", "x0", "tau", "y", "tf", "cost", "weights")

#: A yaw turn psi(t_f) - psi(0) above this (rad), either way, is "far" (`TurnClass`).
FAR_TURN = 2.0


class TurnClass(enum.IntEnum):
    """Classes of library landings by their yaw turn psi(t_f) - psi(0), for
    `LandingLibrary.nearest`: extremals of one state that turn differently are different
    branches, and a march from a landing tends to stay on that landing's branch.

    `ANY`: every landing; `LEFT` (`RIGHT`): turns >= 0 (< 0); `LEFT_FAR` (`RIGHT_FAR`): turns
    by more than `FAR_TURN` to the left (right); `SMALL`: turns by at most `FAR_TURN`.
    """

    ANY = 0
    LEFT = 1
    RIGHT = -1
    LEFT_FAR = 2
    RIGHT_FAR = -2
    SMALL = 3

    @staticmethod
    def of(turn):
        """The far-or-small class (`SMALL`, `LEFT_FAR`, `RIGHT_FAR`) of each yaw turn (NumPy)."""
        turn = np.asarray(turn)
        return np.where(np.abs(turn) <= FAR_TURN, TurnClass.SMALL,
                        np.where(turn > 0, TurnClass.LEFT_FAR, TurnClass.RIGHT_FAR)).astype(np.int32)


def _in_class(turn, turn_class):
    """(B, L) whether each landing's yaw turn (L,) is in each row's class (B,)."""
    t, c = turn[None], turn_class[:, None]
    return jnp.select([c == TurnClass.LEFT, c == TurnClass.RIGHT, c == TurnClass.LEFT_FAR,
                       c == TurnClass.RIGHT_FAR, c == TurnClass.SMALL],
                      [t >= 0, t < 0, t > FAR_TURN, t < -FAR_TURN, jnp.abs(t) <= FAR_TURN],
                      jnp.ones_like(t, bool))


def canonical(model: Quadrotor, x: Float[Array, "*B 12"]) -> Float[Array, "*B 12"]:
    """Return the states turned about the vertical so that their yaw is 0."""
    turned, _ = model.rotated_about_vertical(x, jnp.zeros_like(x), -x[..., 8])
    return turned


class LandingLibrary(eqx.Module):
    """Solved landings in canonical axes (initial yaw 0), for nearest-neighbour warm starts.

    **Fields:**
    - `x0`: (L, 12) canonical initial states.
    - `tau`: (M,) the uniform mesh of the stored paths.
    - `y`: (L, M, 24) canonical state and costate on that mesh.
    - `tf`: (L,) final times; `cost`: (L,) costs.
    - `weights`: (12,) distance weights per canonical state component.
    """

    x0: Float[Array, "L 12"]
    tau: Float[Array, " M"]
    y: Float[Array, "L M 24"]
    tf: Float[Array, " L"]
    cost: Float[Array, " L"]
    weights: Float[Array, " 12"]

    def __check_init__(self):
        n, m = self.x0.shape[0], self.tau.shape[0]
        shapes = dict(x0=(n, 12), tau=(m,), y=(n, m, 24), tf=(n,), cost=(n,), weights=(12,))
        for name, shape in shapes.items():
            if tuple(getattr(self, name).shape) != shape:
                raise ValueError(f"library field {name} has shape {getattr(self, name).shape}, "
                                 f"expected {shape}")
        if n < 1 or m < 3:
            raise ValueError(f"a library needs at least one path of 3 nodes, got {n} of {m}")

    @property
    def size(self) -> int:
        return self.x0.shape[0]

    @property
    def yaw_turn(self) -> Float[Array, " L"]:
        """Each landing's yaw turn psi(t_f) - psi(0) (rad)."""
        return self.y[:, -1, 8] - self.y[:, 0, 8]

    def _scaled(self, model: Quadrotor, x0: Float[Array, "B 12"]):
        """Each x0 and each landing's initial state in the coordinates of the distance: canonical
        (yaw 0), scaled by `weights`."""
        w = self.weights.astype(x0.dtype)
        return canonical(model, x0) * w, self.x0.astype(x0.dtype) * w

    def far_ratio(self, model: Quadrotor, x0: Float[Array, "B 12"]) -> Float[Array, " B"]:
        """Return each x0's distance (as in `nearest`) to its nearest landing that turns far
        in yaw (`LEFT_FAR` or `RIGHT_FAR`) over that to its nearest `SMALL` one (inf where the
        library has no landing of one of the two kinds)."""
        query, keys = self._scaled(model, x0)
        d2 = jnp.sum((query[:, None, :] - keys[None]) ** 2, axis=-1)  # exact at 0, unlike `nearest`'s
        far = jnp.abs(self.yaw_turn) > FAR_TURN
        nearest = lambda mask: jnp.sqrt(jnp.min(jnp.where(mask[None], d2, jnp.inf), axis=1))
        ratio = nearest(far) / nearest(~far)
        return jnp.where(jnp.any(far) & jnp.any(~far), ratio, jnp.inf)

    def nearest(self, model: Quadrotor, x0: Float[Array, "B 12"], k: int,
                by_turn: bool = False, turn: Int[Array, " B"] | None = None) -> Int[Array, "B k"]:
        """Return the indices of the k library landings nearest to each x0 (nearest first).

        The distance is Euclidean in canonical coordinates scaled by `weights`. With `by_turn`
        (k even) the columns alternate between the nearest landings that turn one way in yaw
        (psi(t_f) >= psi(0)) and those that turn the other way, nearest first in each:
        extremals of nearly equal cost that turn opposite ways are common, and continuing from
        a neighbour tends to stay on its side. `turn` (B,) restricts each row to the landings of
        its `TurnClass` (nearest first); rows where it is `ANY` (0) are as without it. A row
        whose class holds fewer than k landings gets the nearest others after them.
        """
        query, keys = self._scaled(model, x0)
        d2 = (jnp.sum(query**2, -1)[:, None] - 2.0 * query @ keys.T + jnp.sum(keys**2, -1)[None])
        left = self.yaw_turn >= 0
        if not by_turn:
            index = jax.lax.top_k(-d2, k)[1]
        else:
            if k % 2:
                raise ValueError(f"by_turn needs an even k, got {k}")
            _, one_way = jax.lax.top_k(-jnp.where(left, d2, jnp.inf), k // 2)
            _, other_way = jax.lax.top_k(-jnp.where(left, jnp.inf, d2), k // 2)
            index = jnp.stack([one_way, other_way], axis=-1).reshape(x0.shape[0], k)
        if turn is None:
            return index
        allowed = _in_class(self.yaw_turn, turn)
        # Landings outside the class rank after every one inside it (finite, unlike inf).
        big = jnp.max(d2) + 1.0
        _, restricted = jax.lax.top_k(-jnp.where(allowed, d2, d2 + big), k)
        return jnp.where((turn == TurnClass.ANY)[:, None], index, restricted)

    def warm_starts(
        self, model: Quadrotor, pmp: PontryaginSystem, x0: Float[Array, "B 12"],
        index: Int[Array, " B"], tau: Float[Array, " N"],
    ):
        """Return each x0's library landing `index`, turned to x0's initial yaw, on mesh tau.

        **Returns:**
        (x_start (B, 12), y (B, N, 24), tf (B,)): the turned landing's initial state (equal to
        x0's yaw), its state and costate on `tau`, and its final time.
        """
        dtype = x0.dtype
        y_src = self.y[index].astype(dtype)
        tf = self.tf[index].astype(dtype)
        tau_src = self.tau.astype(dtype)
        f_src = tf[:, None, None] * jax.vmap(jax.vmap(pmp.canonical_rhs))(y_src)
        y = jax.vmap(lambda y_, f_: hermite_evaluate(tau_src, y_, f_, tau.astype(dtype))[0])(y_src, f_src)
        angle = x0[:, 8] - y[:, 0, 8]
        x, lam = model.rotated_about_vertical(y[..., :12], y[..., 12:], angle[:, None])
        return x[:, 0], jnp.concatenate([x, lam], -1), tf


def library_from_solutions(
    model: Quadrotor,
    x: Float[np.ndarray, "L M 12"],
    lam: Float[np.ndarray, "L M 12"],
    tf: Float[np.ndarray, " L"],
    cost: Float[np.ndarray, " L"],
    n_nodes: int = 41,
    weights: Float[np.ndarray, " 12"] = DEFAULT_WEIGHTS,
) -> LandingLibrary:
    """Return a library of landings sampled uniformly in scaled time (t = tf * linspace(0, 1, M)).

    **Arguments:**
    - `model`: the quadrotor they solve (its canonical system resamples the paths).
    - `x`, `lam`: (L, M, 12) state and costate at M uniform scaled times.
    - `tf`, `cost`: (L,) final times and costs.
    - `n_nodes`: nodes of the stored uniform mesh.
    - `weights`: distance weights (`DEFAULT_WEIGHTS`).

    **Returns:**
    A `LandingLibrary` in canonical axes, stored in float32.
    """
    x, lam = np.asarray(x, np.float64), np.asarray(lam, np.float64)
    tf, cost = np.asarray(tf, np.float64), np.asarray(cost, np.float64)
    keep = np.isfinite(tf) & np.all(np.isfinite(x), axis=(1, 2)) & np.all(np.isfinite(lam), axis=(1, 2))
    x, lam, tf, cost = x[keep], lam[keep], tf[keep], cost[keep]
    pmp = PontryaginSystem(model)
    y = jnp.concatenate([jnp.asarray(x), jnp.asarray(lam)], -1)
    tau_src = jnp.linspace(0.0, 1.0, y.shape[1], dtype=y.dtype)
    tau = jnp.linspace(0.0, 1.0, n_nodes, dtype=y.dtype)
    f = jnp.asarray(tf)[:, None, None] * jax.vmap(jax.vmap(pmp.canonical_rhs))(y)
    y = jax.vmap(lambda y_, f_: hermite_evaluate(tau_src, y_, f_, tau)[0])(y, f)
    xc, lamc = model.rotated_about_vertical(y[..., :12], y[..., 12:], -y[:, :1, 8])
    y = jnp.concatenate([xc, lamc], -1)
    f32 = lambda a: jnp.asarray(a, jnp.float32)
    return LandingLibrary(x0=f32(y[:, 0, :12]), tau=f32(tau), y=f32(y), tf=f32(tf), cost=f32(cost),
                          weights=f32(weights))


def save_library(path: str | os.PathLike, library: LandingLibrary) -> Path:
    """Write `library` to an .npz file (atomically: a temporary file, then a rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        np.savez_compressed(fh, format_version=np.int64(FORMAT_VERSION),
                            **{k: np.asarray(getattr(library, k)) for k in _KEYS[1:]})
    os.replace(tmp, path)
    return path


def load_library(path: str | os.PathLike) -> LandingLibrary:
    """Read a library written by `save_library`; raise ValueError if the file is not one."""
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: np.asarray(data[k]) for k in _KEYS if k in data.files}
    except (OSError, zipfile.BadZipFile, EOFError, ValueError) as error:
        raise ValueError(f"{path} is not a readable landing library: {error}") from error
    missing = [k for k in _KEYS if k not in arrays]
    if missing:
        raise ValueError(f"{path} is not a landing library (missing {missing})")
    if int(arrays["format_version"]) != FORMAT_VERSION:
        raise ValueError(f"{path}: library format {int(arrays['format_version'])}, "
                         f"this version reads {FORMAT_VERSION}")
    for k in _KEYS[1:]:
        if not np.all(np.isfinite(arrays[k])):
            raise ValueError(f"{path}: non-finite values in {k}")
    return LandingLibrary(**{k: jnp.asarray(arrays[k], jnp.float32) for k in _KEYS[1:]})


def default_library_path() -> Path:
    """Return the path of the library shipped with the package."""
    return Path(__file__).with_name("default_library.npz")


def default_library() -> LandingLibrary:
    """Return the shipped library (see `python -m landing_jax library --help`)."""
    return load_library(default_library_path())
