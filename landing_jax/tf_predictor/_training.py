"""Training of `MLPTfPredictor` by Adam on the mean squared error of t_f.

optax is imported where a network is trained, not with the package: `import landing_jax`
(every new process that solves) need not pay for it.
"""

from typing import TYPE_CHECKING

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree
from jaxtyping import Array, ArrayLike, Float, Int, PRNGKeyArray

from ._predictors import MLPTfPredictor, _as_state

if TYPE_CHECKING:
    import optax


def _trainable(model: MLPTfPredictor):
    """Filter spec: only the network's weights and biases are trained (the normalisation
    statistics stay fixed)."""
    spec = jax.tree_util.tree_map(lambda _: False, model)
    return eqx.tree_at(
        lambda m: m.mlp, spec, replace=jax.tree_util.tree_map(eqx.is_inexact_array, model.mlp)
    )


@eqx.filter_jit
def _epoch(
    flat_params: Float[Array, " P"],
    unravel,
    static,
    opt_state,
    optimiser: "optax.GradientTransformation",
    order: Int[Array, " S*b"],
    x_train: Float[Array, "N 12"],
    tf_train: Float[Array, " N"],
    x_val: Float[Array, "M 12"],
    tf_val: Float[Array, " M"],
    loss_scale: Float[Array, ""],
    n_batches: int,
):
    """Run one epoch: a scan of Adam steps over the minibatches of the shuffled training rows
    `order`. Return the new (flat_params, opt_state), the training RMSE over the epoch's
    minibatches and the validation RMSE after the epoch."""
    import optax

    xb = x_train[order].reshape(n_batches, -1, x_train.shape[-1])
    yb = tf_train[order].reshape(n_batches, -1)

    def squared_error(flat, x, y):
        model = eqx.combine(unravel(flat), static)
        return jnp.mean((model.predict_batch(x) - y) ** 2)

    def loss(flat, x, y):
        mse = squared_error(flat, x, y)
        return mse / loss_scale**2, mse

    def step(carry, batch):
        flat, state = carry
        grads, mse = jax.grad(loss, has_aux=True)(flat, *batch)
        updates, state = optimiser.update(grads, state, flat)
        return (optax.apply_updates(flat, updates), state), mse

    (flat_params, opt_state), mse = jax.lax.scan(step, (flat_params, opt_state), (xb, yb))
    train_rmse = jnp.sqrt(jnp.mean(mse))
    if x_val.shape[0] > 0:
        val_rmse = jnp.sqrt(squared_error(flat_params, x_val, tf_val))
    else:
        val_rmse = jnp.full((), jnp.nan, x_train.dtype)
    return flat_params, opt_state, train_rmse, val_rmse


def train_mlp(
    x0: Float[ArrayLike, "N 12"],
    tf: Float[ArrayLike, " N"],
    *,
    key: PRNGKeyArray,
    learning_rate: float = 2e-3,
    epochs: int = 500,
    batch_size: int = 128,
    validation_fraction: float = 0.1,
    width_size: int = 64,
    depth: int = 3,
    activation: str = "tanh",
) -> tuple[MLPTfPredictor, dict[str, np.ndarray]]:
    """Fit an `MLPTfPredictor` to final times tf (N,) of initial states x0 (N, 12).

    A random `validation_fraction` of the samples (at least one when the fraction is positive
    and N >= 2) is held out; the normalisation statistics come from the rest, the training set.
    Each epoch shuffles the training set (with `jax.random`) into floor(N_train / batch_size)
    minibatches (one full batch when N_train < batch_size) and takes one Adam step per minibatch
    on the mean squared error of t_f, divided by the variance of the training t_f; the whole
    epoch is one jit-compiled `lax.scan`.

    Returns the trained predictor (after the last epoch) and a history dict of numpy arrays:
    "train_rmse" (seconds, shape (epochs,): the root mean of the epoch's minibatch squared
    errors, as seen during the epoch), "val_rmse" (seconds, shape (epochs,): on the whole
    validation set after each epoch; NaN without a validation set), "train_index" and
    "val_index" (the rows of x0 in each split).
    """
    x0 = _as_state(x0)
    tf = jnp.asarray(tf, dtype=x0.dtype)
    if x0.ndim != 2 or tf.shape != x0.shape[:1]:
        raise ValueError(f"expected x0 (N, 12) and tf (N,), got {x0.shape} and {tf.shape}")
    if not 0.0 <= validation_fraction < 1.0:
        raise ValueError(f"validation_fraction must be in [0, 1), got {validation_fraction}")
    n = x0.shape[0]
    n_val = int(round(validation_fraction * n))
    if validation_fraction > 0 and n >= 2:
        n_val = max(n_val, 1)
    n_train = n - n_val
    if n_train < 1:
        raise ValueError(f"no training samples left out of {n}")
    split_key, init_key, shuffle_key = jax.random.split(key, 3)
    order = jax.random.permutation(split_key, n)
    train_index, val_index = order[:n_train], order[n_train:]
    x_train, tf_train = x0[train_index], tf[train_index]
    x_val, tf_val = x0[val_index], tf[val_index]

    model = MLPTfPredictor.from_data(
        x_train, tf_train, width_size=width_size, depth=depth, activation=activation, key=init_key
    )
    params, static = eqx.partition(model, _trainable(model))
    flat_params, unravel = ravel_pytree(params)  # one vector: fewer, larger Adam ops
    import optax

    optimiser = optax.adam(learning_rate)
    opt_state = optimiser.init(flat_params)
    tf_std = jnp.std(tf_train)
    loss_scale = jnp.where(tf_std > 0, tf_std, jnp.maximum(jnp.mean(tf_train), 1.0))

    batch = min(batch_size, n_train)
    n_batches = n_train // batch
    train_rmse = np.empty(epochs)
    val_rmse = np.empty(epochs)
    for epoch, epoch_key in enumerate(jax.random.split(shuffle_key, epochs)):
        order = jax.random.permutation(epoch_key, n_train)[: n_batches * batch]
        flat_params, opt_state, train_rmse[epoch], val_rmse[epoch] = _epoch(
            flat_params,
            unravel,
            static,
            opt_state,
            optimiser,
            order,
            x_train,
            tf_train,
            x_val,
            tf_val,
            loss_scale,
            n_batches,
        )
    history = {
        "train_rmse": train_rmse,
        "val_rmse": val_rmse,
        "train_index": np.asarray(train_index),
        "val_index": np.asarray(val_index),
    }
    return eqx.combine(unravel(flat_params), static), history
