"""Supervised fitting of a `LearnedFeedback` to optimal (state, control or costate) pairs.

The loss is the weighted mean square error of the normalised outputs: the network's raw output
against (target - output_mean) / output_scale, so every output counts on the same scale. The
features are computed once (the yaw turn is not redone every epoch); each epoch is one jitted
`lax.scan` over the minibatches of a fresh permutation; Adam, with a learning rate decaying like
a cosine over all steps. Only the MLP is trained; the normalisation stays that of the network.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array, ArrayLike, Float, PRNGKeyArray

from ._features import features
from ._network import LearnedFeedback


class FitHistory(eqx.Module):
    """Per-epoch losses: `train` (E,) the mean minibatch loss; `validation` (E,) the loss on the
    held-out pairs (NaN without them)."""

    train: Float[Array, " E"]
    validation: Float[Array, " E"]


def _inputs(net: LearnedFeedback, x, targets):
    feats = (features(jnp.asarray(x)) - net.feature_mean) / net.feature_scale
    goal = (jnp.asarray(targets) - net.output_mean) / net.output_scale
    return feats, goal


def feedback_loss(net: LearnedFeedback, x: Float[ArrayLike, "K 12"], targets: Float[ArrayLike, "K p"],
                  output_weight: Float[ArrayLike, " p"] | None = None) -> Float[Array, ""]:
    """Return the normalised weighted mean square error of `net` on the pairs (x, targets)."""
    feats, goal = _inputs(net, x, targets)
    w = jnp.ones(goal.shape[1]) if output_weight is None else jnp.asarray(output_weight)
    return jnp.mean(jnp.sum(w * (jax.vmap(net.mlp)(feats) - goal) ** 2, axis=1)) / jnp.sum(w)


def fit_feedback(
    net: LearnedFeedback,
    x: Float[ArrayLike, "K 12"],
    targets: Float[ArrayLike, "K p"],
    *,
    key: PRNGKeyArray,
    epochs: int = 200,
    batch_size: int = 512,
    learning_rate: float = 2e-3,
    final_learning_rate: float = 1e-5,
    output_weight: Float[ArrayLike, " p"] | None = None,
    validation: tuple[Float[ArrayLike, "V 12"], Float[ArrayLike, "V p"]] | None = None,
    progress=None,
) -> tuple[LearnedFeedback, FitHistory]:
    """Fit `net` to the pairs (x, targets) by Adam.

    **Arguments:**
    - `net`: the network to train (its normalisation is kept; e.g. from `make_feedback_network`,
      or the network of the previous sampling round).
    - `x` (K, 12), `targets` (K, p): the pairs (see `training_targets`).
    - `key`: minibatch order.
    - `epochs`, `batch_size` (the last partial minibatch of an epoch is dropped),
      `learning_rate` -> `final_learning_rate` (cosine decay).
    - `output_weight` (p,): a weight per output in the loss (default ones).
    - `validation`: held-out pairs whose loss is recorded each epoch.
    - `progress`: None, or a callable (epoch, train loss, validation loss) called each epoch.

    **Returns:** (the trained network, a `FitHistory`).
    """
    feats, goal = _inputs(net, x, targets)
    n_pairs = feats.shape[0]
    batch_size = min(batch_size, n_pairs)
    n_batches = n_pairs // batch_size
    w = jnp.ones(goal.shape[1]) if output_weight is None else jnp.asarray(output_weight, dtype=goal.dtype)
    w = w / jnp.sum(w)
    schedule = optax.cosine_decay_schedule(learning_rate, max(epochs * n_batches, 1),
                                           alpha=final_learning_rate / learning_rate)
    optimiser = optax.adam(schedule)
    params, static = eqx.partition(net.mlp, eqx.is_inexact_array)
    opt_state = optimiser.init(params)

    def loss(params, fb, gb):
        mlp = eqx.combine(params, static)
        return jnp.mean(jnp.sum(w * (jax.vmap(mlp)(fb) - gb) ** 2, axis=1))

    @eqx.filter_jit
    def epoch(params, opt_state, key):
        order = jax.random.permutation(key, n_pairs)[: n_batches * batch_size].reshape(n_batches, batch_size)

        def step(carry, idx):
            params, opt_state = carry
            value, grads = jax.value_and_grad(loss)(params, feats[idx], goal[idx])
            updates, opt_state = optimiser.update(grads, opt_state, params)
            return (optax.apply_updates(params, updates), opt_state), value

        (params, opt_state), values = jax.lax.scan(step, (params, opt_state), order)
        return params, opt_state, jnp.mean(values)

    if validation is not None:
        v_feats, v_goal = _inputs(net, *validation)
        v_loss = eqx.filter_jit(lambda p: loss(p, v_feats, v_goal))
    history = np.full((epochs, 2), np.nan)
    for e, k in enumerate(jax.random.split(key, epochs)):
        params, opt_state, train_loss = epoch(params, opt_state, k)
        history[e, 0] = float(train_loss)
        if validation is not None:
            history[e, 1] = float(v_loss(params))
        if progress is not None:
            progress(e, history[e, 0], history[e, 1])
    net = eqx.tree_at(lambda n: n.mlp, net, eqx.combine(params, static))
    return net, FitHistory(jnp.asarray(history[:, 0]), jnp.asarray(history[:, 1]))
