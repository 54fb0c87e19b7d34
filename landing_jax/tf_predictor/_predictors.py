"""Predictors of the optimal final time t_f from the initial state x0.

All predictors map x0 of shape (*B, 12) (state layout x = (p, v_b, eta, w_b), z = x0[..., 2] is
the altitude, positive up) to t_f of shape (*B,). They are equinox modules, so they can be
jit-compiled, vmapped and differentiated with respect to x0 (the features below use a safe
square root, so gradients are finite even at |p_xy| = 0 or z0 = 0).
"""

import abc
from collections.abc import Callable, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, PRNGKeyArray

from ..models.quadrotor import STATE_NAMES

N_STATE = 12


def _safe_sqrt(s: Float[Array, "*B"]) -> Float[Array, "*B"]:
    """Return sqrt(max(s, 0)), with a finite (zero) gradient where s <= 0."""
    positive = s > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, s, 1.0)), 0.0)


#: Named scalar features of x0 (shape (*B, 12) -> (*B,)). Besides these, every name in
#: `landing_jax.models.STATE_NAMES` ("x", "y", "z", "vx", ..., "r") selects that raw component.
FEATURES: dict[str, Callable[[Float[Array, "*B 12"]], Float[Array, "*B"]]] = {
    "sqrt_z": lambda x0: _safe_sqrt(x0[..., 2]),
    "rho_xy": lambda x0: _safe_sqrt(x0[..., 0] ** 2 + x0[..., 1] ** 2),
}
FEATURES.update({name: (lambda x0, i=i: x0[..., i]) for i, name in enumerate(STATE_NAMES)})

#: The "altitude" features, the best measured linear basis: (sqrt(max(z0, 0)), |p_xy|, z0).
DEFAULT_FEATURES: tuple[str, ...] = ("sqrt_z", "rho_xy", "z")


def tf_features(
    x0: Float[ArrayLike, "*B 12"], feature_names: Sequence[str] = DEFAULT_FEATURES
) -> Float[Array, "*B F"]:
    """Return the features of x0 used by the linear predictor, shape (*B, len(feature_names)).

    Feature names are the keys of `FEATURES`: "sqrt_z" = sqrt(max(z0, 0)), "rho_xy" = |p_xy| =
    sqrt(x0^2 + y0^2), or a state component name from `STATE_NAMES` ("x", "y", "z", "vx", "vy",
    "vz", "phi", "theta", "psi", "p", "q", "r") for that raw component. The default is
    `DEFAULT_FEATURES` = ("sqrt_z", "rho_xy", "z"). No constant column: the bias is separate.
    """
    x0 = _as_state(x0)
    unknown = [name for name in feature_names if name not in FEATURES]
    if unknown:
        raise ValueError(f"unknown t_f feature(s) {unknown}; known: {sorted(FEATURES)}")
    return jnp.stack([FEATURES[name](x0) for name in feature_names], axis=-1)


def _as_state(x0: Float[ArrayLike, "*B 12"]) -> Float[Array, "*B 12"]:
    x0 = jnp.asarray(x0)
    if x0.ndim == 0 or x0.shape[-1] != N_STATE:
        raise ValueError(f"expected initial state(s) of shape (*B, {N_STATE}), got {x0.shape}")
    if not jnp.issubdtype(x0.dtype, jnp.inexact):
        x0 = x0.astype(jnp.result_type(float))
    return x0


class AbstractTfPredictor(eqx.Module):
    """A map x0 -> t_f. Call it with states of shape (B, 12) to get t_f of shape (B,), or with
    a single state (12,) to get a scalar; any leading batch shape (*B, 12) -> (*B,) works.

    Subclasses implement `predict_batch`.
    """

    @abc.abstractmethod
    def predict_batch(self, x0: Float[Array, "B 12"]) -> Float[Array, " B"]:
        """Return the predicted final times, shape (B,), for states x0 of shape (B, 12)."""

    def __call__(self, x0: Float[ArrayLike, "*B 12"]) -> Float[Array, "*B"]:
        """Return the predicted final time(s): shape (*B,) for x0 of shape (*B, 12)."""
        x0 = _as_state(x0)
        batch_shape = x0.shape[:-1]
        tf = self.predict_batch(x0.reshape(-1, N_STATE))
        return tf.reshape(batch_shape)


class ConstantTfPredictor(AbstractTfPredictor):
    """Predict the same t_f = `value` (seconds) for every initial state."""

    value: Float[Array, ""]

    def __init__(self, value: Float[ArrayLike, ""] = 24.0):
        value = jnp.asarray(value)
        self.value = value.astype(jnp.result_type(float, value.dtype))

    def __check_init__(self):
        if self.value.shape != ():
            raise ValueError(f"value must be a scalar, got shape {self.value.shape}")

    def predict_batch(self, x0: Float[Array, "B 12"]) -> Float[Array, " B"]:
        """Return `value` broadcast to shape (B,)."""
        return jnp.broadcast_to(self.value, x0.shape[:1])


class LinearTfPredictor(AbstractTfPredictor):
    """Predict t_f = bias + weights . tf_features(x0, feature_names).

    **Fields:** `weights` (F,), `bias` (), `feature_names` (static tuple of F names, see
    `tf_features`). Fit one with `fit_linear` / `LinearTfPredictor.fit`.
    """

    weights: Float[Array, " F"]
    bias: Float[Array, ""]
    feature_names: tuple[str, ...] = eqx.field(static=True)

    def __init__(
        self,
        weights: Float[ArrayLike, " F"],
        bias: Float[ArrayLike, ""],
        feature_names: Sequence[str] = DEFAULT_FEATURES,
    ):
        weights = jnp.asarray(weights)
        self.weights = weights.astype(jnp.result_type(float, weights.dtype))
        self.bias = jnp.asarray(bias, dtype=self.weights.dtype)
        self.feature_names = tuple(feature_names)

    def __check_init__(self):
        if self.weights.shape != (len(self.feature_names),):
            raise ValueError(
                f"weights have shape {self.weights.shape}, expected ({len(self.feature_names)},)"
                f" for feature_names {self.feature_names}"
            )
        if self.bias.shape != ():
            raise ValueError(f"bias must be a scalar, got shape {self.bias.shape}")
        unknown = [name for name in self.feature_names if name not in FEATURES]
        if unknown:
            raise ValueError(f"unknown t_f feature(s) {unknown}; known: {sorted(FEATURES)}")

    def predict_batch(self, x0: Float[Array, "B 12"]) -> Float[Array, " B"]:
        """Return bias + features @ weights, shape (B,)."""
        return self.bias + tf_features(x0, self.feature_names) @ self.weights

    @classmethod
    def fit(
        cls,
        x0: Float[ArrayLike, "N 12"],
        tf: Float[ArrayLike, " N"],
        feature_names: Sequence[str] = DEFAULT_FEATURES,
    ) -> "LinearTfPredictor":
        """Same as `fit_linear`."""
        return fit_linear(x0, tf, feature_names)


def fit_linear(
    x0: Float[ArrayLike, "N 12"],
    tf: Float[ArrayLike, " N"],
    feature_names: Sequence[str] = DEFAULT_FEATURES,
) -> LinearTfPredictor:
    """Return the least-squares `LinearTfPredictor` of tf (N,) on the features of x0 (N, 12).

    Solved by `jnp.linalg.lstsq` (SVD, minimum-norm where features are collinear, e.g. the raw
    angular rates, which are zero on the paper's initial set).
    """
    x0 = _as_state(x0)
    tf = jnp.asarray(tf, dtype=x0.dtype)
    if x0.ndim != 2 or tf.shape != x0.shape[:1]:
        raise ValueError(f"expected x0 (N, 12) and tf (N,), got {x0.shape} and {tf.shape}")
    features = tf_features(x0, feature_names)
    design = jnp.concatenate([jnp.ones_like(features[:, :1]), features], axis=1)
    coefficients, *_ = jnp.linalg.lstsq(design, tf)
    return LinearTfPredictor(coefficients[1:], coefficients[0], feature_names)


#: The reference fit over the paper's initial set: t_f ~ 1.395 + 2.697 sqrt(z0) - 0.0252 |p_xy|
#: (rmse 0.85 s). Returned by `reference_linear_predictor`.
REFERENCE_LINEAR_FIT = {"bias": 1.395, "sqrt_z": 2.697, "rho_xy": -0.0252}


def reference_linear_predictor() -> LinearTfPredictor:
    """Return the reference linear fit t_f = 1.395 + 2.697 sqrt(z0) - 0.0252 |p_xy| (rmse 0.85 s
    over the paper's initial set); the fallback of `default_predictor`."""
    return LinearTfPredictor(
        [REFERENCE_LINEAR_FIT["sqrt_z"], REFERENCE_LINEAR_FIT["rho_xy"]],
        REFERENCE_LINEAR_FIT["bias"],
        ("sqrt_z", "rho_xy"),
    )


# Plain functions of this module, not jnp.tanh and the like themselves: those are jitted
# functions, which a cluster's task (pickled by value) brings to a worker without their name,
# so the compiled programs' key, which names the activation, differed there and every worker
# compiled its own stages (one ulp off the driver's answers, on one core). These pickle by
# reference and trace to the same operations.
def tanh(x: Array) -> Array:
    return jnp.tanh(x)


def softplus(x: Array) -> Array:
    return jax.nn.softplus(x)


def relu(x: Array) -> Array:
    return jax.nn.relu(x)


def silu(x: Array) -> Array:
    return jax.nn.silu(x)


ACTIVATIONS: dict[str, Callable[[Array], Array]] = {"tanh": tanh, "softplus": softplus, "relu": relu, "silu": silu}


class MLPTfPredictor(AbstractTfPredictor):
    """A multilayer perceptron x0 -> t_f (the paper's 3 x 64 network by default), with input
    normalisation and a positive, scaled output:

        t_f = exp(log_tf_mean + log_tf_scale * mlp((x0 - x0_mean) / x0_scale)).

    The network works on O(1) inputs and outputs whatever the units, and the exponential keeps
    every prediction strictly positive (a final time must be), also far outside the training
    set. The statistics are fixed fields, not trained: `x0_mean`, `x0_scale` (12,) (the training
    mean and standard deviation; a component with zero spread, like the angular rates on the
    paper's initial set, gets scale 1), `log_tf_mean`, `log_tf_scale` () (of log t_f).

    **Fields:** `mlp` (`eqx.nn.MLP`, 12 -> scalar), the four statistics above, and the static
    hyperparameters `width_size`, `depth`, `activation` (a key of `ACTIVATIONS`).
    """

    mlp: eqx.nn.MLP
    x0_mean: Float[Array, " 12"]
    x0_scale: Float[Array, " 12"]
    log_tf_mean: Float[Array, ""]
    log_tf_scale: Float[Array, ""]
    width_size: int = eqx.field(static=True)
    depth: int = eqx.field(static=True)
    activation: str = eqx.field(static=True)

    def __init__(
        self,
        x0_mean: Float[ArrayLike, " 12"] | None = None,
        x0_scale: Float[ArrayLike, " 12"] | None = None,
        log_tf_mean: Float[ArrayLike, ""] = 0.0,
        log_tf_scale: Float[ArrayLike, ""] = 1.0,
        *,
        width_size: int = 64,
        depth: int = 3,
        activation: str = "tanh",
        dtype=None,
        key: PRNGKeyArray,
    ):
        """Build a freshly initialised network. `x0_mean` / `x0_scale` default to 0 / 1 (no
        normalisation); use `MLPTfPredictor.from_data` to take them from a training set."""
        if activation not in ACTIVATIONS:
            raise ValueError(f"unknown activation {activation!r}; known: {sorted(ACTIVATIONS)}")
        dtype = jnp.result_type(float) if dtype is None else dtype
        self.mlp = eqx.nn.MLP(
            N_STATE,
            "scalar",
            width_size,
            depth,
            activation=ACTIVATIONS[activation],
            dtype=dtype,
            key=key,
        )
        self.x0_mean = jnp.asarray(jnp.zeros(N_STATE) if x0_mean is None else x0_mean, dtype)
        self.x0_scale = jnp.asarray(jnp.ones(N_STATE) if x0_scale is None else x0_scale, dtype)
        self.log_tf_mean = jnp.asarray(log_tf_mean, dtype)
        self.log_tf_scale = jnp.asarray(log_tf_scale, dtype)
        self.width_size = width_size
        self.depth = depth
        self.activation = activation

    def __check_init__(self):
        if self.x0_mean.shape != (N_STATE,) or self.x0_scale.shape != (N_STATE,):
            raise ValueError(
                f"x0_mean and x0_scale must have shape ({N_STATE},), got "
                f"{self.x0_mean.shape} and {self.x0_scale.shape}"
            )
        if self.log_tf_mean.shape != () or self.log_tf_scale.shape != ():
            raise ValueError("log_tf_mean and log_tf_scale must be scalars")

    @classmethod
    def from_data(
        cls,
        x0: Float[ArrayLike, "N 12"],
        tf: Float[ArrayLike, " N"],
        *,
        width_size: int = 64,
        depth: int = 3,
        activation: str = "tanh",
        key: PRNGKeyArray,
    ) -> "MLPTfPredictor":
        """Return an untrained network whose normalisation statistics are those of (x0, tf)."""
        x0 = _as_state(x0)
        tf = jnp.asarray(tf, dtype=x0.dtype)
        if jnp.any(tf <= 0):
            raise ValueError("final times must be positive")
        x0_std = jnp.std(x0, axis=0)
        tiny = 1e-8 * (1.0 + jnp.max(jnp.abs(x0), axis=0))
        x0_scale = jnp.where(x0_std > tiny, x0_std, 1.0)
        log_tf = jnp.log(tf)
        log_tf_std = jnp.std(log_tf)
        log_tf_scale = jnp.where(log_tf_std > 1e-8, log_tf_std, 1.0)
        return cls(
            jnp.mean(x0, axis=0),
            x0_scale,
            jnp.mean(log_tf),
            log_tf_scale,
            width_size=width_size,
            depth=depth,
            activation=activation,
            dtype=x0.dtype,
            key=key,
        )

    def predict_batch(self, x0: Float[Array, "B 12"]) -> Float[Array, " B"]:
        """Return the predicted final times, shape (B,), all positive."""
        z = jax.vmap(self.mlp)((x0 - self.x0_mean) / self.x0_scale)
        return jnp.exp(self.log_tf_mean + self.log_tf_scale * z)


def _dtype_of(predictor: AbstractTfPredictor) -> np.dtype:
    """Return the dtype of the predictor's first floating-point array leaf."""
    for leaf in jax.tree_util.tree_leaves(predictor):
        if eqx.is_inexact_array(leaf):
            return np.dtype(leaf.dtype)
    return np.dtype(jnp.result_type(float))
