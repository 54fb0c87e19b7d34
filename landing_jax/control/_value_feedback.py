"""Feedback control from a learned value function (the paper's section 5, Fig. 7).

A network V(x) is fitted to the optimal cost-to-go of sampled optimal paths; by Pontryagin's
principle (and the Hamilton-Jacobi-Bellman equation) the costate is lambda = dV/dx, so the
closed loop is x' = f(x, u*(x, grad V(x))), with u* the minimiser of the Hamiltonian. The paper
fits V only; `train_value_network` can also fit grad V to the costates of the same samples
(loss = mse(V) + mu mse(grad V, lambda), both normalised), which the labels give for free.

A closed loop (`ValueFeedback.closed_loop`) is integrated by diffrax on a fixed horizon
[0, t_f] (the paper plots [0, t_f*], t_f* the optimal final time): no event stops it near the
terminal set, so the landing error is the distance |g(x(t_f))| of the state at t_f to the
terminal set, and the cost is the paper's objective over [0, t_f], integrated as an extra state.
`ValueFeedback.initial_guess` turns a closed loop into an initial guess (tau, y = (x, grad V), t_f)
for the free-time collocation solver.
"""

from collections.abc import Callable

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array, ArrayLike, Bool, Float, PRNGKeyArray

from ..ocp import AbstractOptimalControlProblem, PontryaginSystem


class ValueNetwork(eqx.Module):
    """V(x) = v_mean + v_scale * MLP((x - x_mean) / x_scale): an MLP on normalised inputs and
    outputs. The normalisation constants are fixed data (from the training set), not trained.

    **Fields:**
    - `mlp`: `eqx.nn.MLP` from R^n to a scalar.
    - `x_mean`, `x_scale` (n,): input shift and scale.
    - `v_mean`, `v_scale` (): output shift and scale.
    """

    mlp: eqx.nn.MLP
    x_mean: Float[Array, " n"]
    x_scale: Float[Array, " n"]
    v_mean: Float[Array, ""]
    v_scale: Float[Array, ""]

    def __call__(self, x: Float[Array, " n"]) -> Float[Array, ""]:
        """Return V(x), a scalar."""
        x_mean, x_scale, v_mean, v_scale = jax.lax.stop_gradient(
            (self.x_mean, self.x_scale, self.v_mean, self.v_scale)
        )
        return v_mean + v_scale * self.mlp((x - x_mean) / x_scale)

    def gradient(self, x: Float[Array, " n"]) -> Float[Array, " n"]:
        """Return grad V(x), shape (n,): the network's costate estimate."""
        return jax.grad(self)(x)


def make_value_network(
    x: Float[ArrayLike, "K n"],
    value: Float[ArrayLike, " K"],
    *,
    key: PRNGKeyArray,
    width: int = 64,
    depth: int = 3,
    activation: Callable = jnp.tanh,
) -> ValueNetwork:
    """Return an untrained `ValueNetwork` (`depth` hidden layers of `width` units; the paper's
    size is 3 x 64 tanh) normalised by the mean and standard deviation of the training states
    `x` (K, n) (per component; a constant component gets scale 1) and values `value` (K,)."""
    x = jnp.asarray(x)
    value = jnp.asarray(value)
    x_std = jnp.std(x, axis=0)
    x_scale = jnp.where(x_std > 1e-8, x_std, 1.0)
    v_scale = jnp.maximum(jnp.std(value), 1e-8)
    mlp = eqx.nn.MLP(x.shape[1], "scalar", width, depth, activation=activation, key=key,
                     dtype=x.dtype)
    return ValueNetwork(mlp, jnp.mean(x, axis=0), x_scale, jnp.mean(value), v_scale)


class TrainingHistory(eqx.Module):
    """Per-epoch means over the minibatches of the two normalised loss terms.

    **Fields:** `value_loss` (E,): mse((V - v) / v_scale); `gradient_loss` (E,):
    mse((grad V - lambda) / lambda_scale), averaged over the n components (lambda_scale is the
    per-component standard deviation of the training costates). Recorded also when mu = 0.
    """

    value_loss: Float[Array, " E"]
    gradient_loss: Float[Array, " E"]


def _losses(net: ValueNetwork, x, value, costate, costate_scale):
    v, g = jax.vmap(jax.value_and_grad(net))(x)
    value_loss = jnp.mean(((v - value) / net.v_scale) ** 2)
    gradient_loss = jnp.mean(((g - costate) / costate_scale) ** 2)
    return value_loss, gradient_loss


def costate_scale(costate: Float[ArrayLike, "K n"]) -> Float[Array, " n"]:
    """Return the per-component scale of costates used to normalise the gradient loss, (n,)."""
    std = jnp.std(jnp.asarray(costate), axis=0)
    return jnp.where(std > 1e-8, std, 1.0)


def value_network_losses(
    net: ValueNetwork,
    x: Float[ArrayLike, "K n"],
    value: Float[ArrayLike, " K"],
    costate: Float[ArrayLike, "K n"],
    scale: Float[ArrayLike, " n"] | None = None,
) -> tuple[Float[Array, ""], Float[Array, ""]]:
    """Return the normalised (value mse, gradient mse) of `net` on the pairs (x, value, costate);
    `scale` (n,) normalises the costate error (default `costate_scale(costate)`)."""
    x, value, costate = jnp.asarray(x), jnp.asarray(value), jnp.asarray(costate)
    scale = costate_scale(costate) if scale is None else jnp.asarray(scale)
    return _losses(net, x, value, costate, scale)


def train_value_network(
    net: ValueNetwork,
    x: Float[ArrayLike, "K n"],
    value: Float[ArrayLike, " K"],
    costate: Float[ArrayLike, "K n"],
    *,
    key: PRNGKeyArray,
    gradient_weight: float = 1.0,
    epochs: int = 500,
    batch_size: int = 128,
    learning_rate: float = 3e-3,
    final_learning_rate: float = 3e-5,
) -> tuple[ValueNetwork, TrainingHistory]:
    """Fit `net` to values (and, with `gradient_weight` mu > 0, to costates) by Adam.

    Loss per minibatch: mse((V(x) - v) / v_scale) + mu * mse((grad_x V(x) - lambda) / lambda_scale),
    grad_x V by `jax.grad` of the network; mu = 0 is the paper's value-only fit. Each epoch is
    one jitted `lax.scan` over the minibatches of a fresh random permutation (the last partial
    minibatch is dropped); the learning rate decays like a cosine from `learning_rate` to
    `final_learning_rate` over all steps. Only `net.mlp` is trained (the normalisation is
    kept).

    **Arguments:** the untrained network; training pairs x (K, n), value (K,), costate (K, n).

    **Returns:** (the trained network, a `TrainingHistory` with E = `epochs`).
    """
    x, value, costate = jnp.asarray(x), jnp.asarray(value), jnp.asarray(costate)
    n_pairs = x.shape[0]
    batch_size = min(batch_size, n_pairs)
    n_batches = n_pairs // batch_size
    scale = costate_scale(costate)
    schedule = optax.cosine_decay_schedule(
        learning_rate, epochs * n_batches, alpha=final_learning_rate / learning_rate
    )
    optimiser = optax.adam(schedule)
    # only the MLP is trained: the normalisation constants stay those of the data
    trainable = jax.tree_util.tree_map(lambda _: False, net)
    mlp_arrays = jax.tree_util.tree_map(eqx.is_inexact_array, net.mlp)
    trainable = eqx.tree_at(lambda n: n.mlp, trainable, mlp_arrays)
    params, static = eqx.partition(net, trainable)
    opt_state = optimiser.init(params)

    def loss(params, xb, vb, lb):
        value_loss, gradient_loss = _losses(eqx.combine(params, static), xb, vb, lb, scale)
        return value_loss + gradient_weight * gradient_loss, (value_loss, gradient_loss)

    @eqx.filter_jit
    def epoch(params, opt_state, key):
        order = jax.random.permutation(key, n_pairs)[: n_batches * batch_size]
        batches = order.reshape(n_batches, batch_size)

        def step(carry, idx):
            params, opt_state = carry
            grads, terms = jax.grad(loss, has_aux=True)(params, x[idx], value[idx], costate[idx])
            updates, opt_state = optimiser.update(grads, opt_state, params)
            return (optax.apply_updates(params, updates), opt_state), terms

        (params, opt_state), (value_loss, gradient_loss) = jax.lax.scan(
            step, (params, opt_state), batches
        )
        return params, opt_state, jnp.mean(value_loss), jnp.mean(gradient_loss)

    history = np.zeros((epochs, 2))
    for e, k in enumerate(jax.random.split(key, epochs)):
        params, opt_state, value_loss, gradient_loss = epoch(params, opt_state, k)
        history[e] = value_loss, gradient_loss
    return eqx.combine(params, static), TrainingHistory(jnp.asarray(history[:, 0]),
                                                        jnp.asarray(history[:, 1]))


class ValueClosedLoop(eqx.Module):
    """One closed loop under value feedback (add a leading batch axis B under vmap).

    **Fields:**
    - `times` (K,): uniform save times on [0, t_f].
    - `states` (K, n), `controls` (K, m): the closed-loop state and control u*(x, grad V(x)) there.
    - `cost` (): integral over [0, t_f] of the running cost L(x, u) (for the quadrotor the
      paper's 1 + |u - u_d|^2), integrated with the state.
    - `landing_error` (): |g(x(t_f))|_2, distance of the final state to the terminal set.
    - `pad_distance` (): |p(t_f)|_2, distance of the final position to the pad (first 3 states).
    - `min_altitude` (): the lowest altitude z (third state) over the save times; negative when
      the closed loop goes through the landing plane (the model has no ground: it flies on).
    - `final_time` (): t_f.
    - `success` (): whether diffrax reached t_f (False: step limit hit or non-finite states,
      e.g. pitch driven to the singular +-pi/2; the other fields are then inf/NaN).
    """

    times: Float[Array, " K"]
    states: Float[Array, "K n"]
    controls: Float[Array, "K m"]
    cost: Float[Array, ""]
    landing_error: Float[Array, ""]
    pad_distance: Float[Array, ""]
    min_altitude: Float[Array, ""]
    final_time: Float[Array, ""]
    success: Bool[Array, ""]


class ValueFeedback(eqx.Module):
    """The feedback u(x) = u*(x, grad V(x)) of a value function V, and its closed loop.

    **Fields:**
    - `model`: the optimal control problem (dynamics f, running cost L, terminal constraint g).
    - `value`: any differentiable map x (n,) -> V(x) () (a `ValueNetwork`, or e.g. an
      `eqx.nn.Linear(n, "scalar")`).
    - `n_save`: number of save times K of a closed loop.
    - `rtol`, `atol`, `max_steps`: diffrax (Tsit5, PID step size control) settings.
    """

    model: AbstractOptimalControlProblem
    value: Callable[[Float[Array, " n"]], Float[Array, ""]]
    n_save: int = eqx.field(static=True, default=101)
    rtol: float = eqx.field(static=True, default=1e-7)
    atol: float = eqx.field(static=True, default=1e-9)
    max_steps: int = eqx.field(static=True, default=8192)

    def costate(self, x: Float[Array, " n"]) -> Float[Array, " n"]:
        """Return grad V(x), shape (n,)."""
        return jax.grad(self.value)(x)

    def control(self, x: Float[Array, " n"]) -> Float[Array, " m"]:
        """Return u*(x, grad V(x)), shape (m,)."""
        return PontryaginSystem(self.model).optimal_control(x, self.costate(x))

    def closed_loop(self, x0: Float[Array, " n"], tf: Float[ArrayLike, ""]) -> ValueClosedLoop:
        """Integrate x' = f(x, u(x)) and c' = L(x, u(x)) from (x0, 0) on [0, tf].

        **Arguments:** x0 (n,); tf () the horizon (e.g. the optimal final time). vmap over both
        for a batch.

        **Returns:** a `ValueClosedLoop` with K = `n_save`.
        """
        n = self.model.n_state
        tf = jnp.asarray(tf, x0.dtype)

        def rhs(t, z, args):
            x = z[:n]
            u = self.control(x)
            return jnp.append(self.model.dynamics(x, u), self.model.running_cost(x, u))

        times = tf * jnp.linspace(0.0, 1.0, self.n_save, dtype=x0.dtype)
        sol = dfx.diffeqsolve(
            dfx.ODETerm(rhs),
            dfx.Tsit5(),
            0.0,
            tf,
            None,
            jnp.append(x0, 0.0),
            saveat=dfx.SaveAt(ts=times),
            stepsize_controller=dfx.PIDController(rtol=self.rtol, atol=self.atol, dtmin=1e-10),
            max_steps=self.max_steps,
            throw=False,
        )
        states, cost = sol.ys[:, :n], sol.ys[-1, n]
        success = (sol.result == dfx.RESULTS.successful) & jnp.all(jnp.isfinite(sol.ys))
        controls = jax.vmap(self.control)(states)
        x_end = states[-1]
        return ValueClosedLoop(
            times=times,
            states=states,
            controls=controls,
            cost=cost,
            landing_error=jnp.linalg.norm(self.model.terminal_constraint(x_end)),
            pad_distance=jnp.linalg.norm(x_end[:3]),
            min_altitude=jnp.min(states[:, 2]),
            final_time=tf,
            success=success,
        )

    def initial_guess(
        self, loop: ValueClosedLoop
    ) -> tuple[Float[Array, " K"], Float[Array, "K 2n"], Float[Array, " 1"]]:
        """Return a free-time BVP initial guess from one closed loop: (tau (K,) = t / t_f in
        [0, 1], y (K, 2n) = (x, grad V(x)) at the save times, p (1,) = (t_f,)). vmap for a batch;
        the shapes are those of `CollocationSolver.solve` with `PontryaginBVP(free_time=True)`."""
        lam = jax.vmap(self.costate)(loop.states)
        tau = loop.times / loop.final_time
        return tau, jnp.concatenate([loop.states, lam], axis=-1), loop.final_time[None]
