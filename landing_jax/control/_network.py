"""A learned state feedback for the quadrotor: an MLP of the state seen at yaw 0.

With a free final time the optimal feedback is time-invariant, u*(x) = argmin_u H(x, dV/dx, u),
so a network of x alone suffices. The network sees the 11 yaw-free features of x turned to yaw 0
(`_features.features`), normalised by the mean and scale of its training states, and gives either

- `"control"`: the control u itself (body-frame thrust and torques, unchanged by the turn), or
- `"costate"`: the costate lambda = dV/dx at the turned state, turned back to the original axes;
  the control is then u*(x, lambda) of Pontryagin's principle (`PontryaginSystem.optimal_control`).

Outputs are normalised too (network output o, value = mean + scale * o), so that every output
is of order one whatever its units. The normalisation constants are data, not trained.

Near the terminal set the optimal feedback is not smooth: the optimal control reaches the set
with |u - u_d| = 1 (H = 0 there), from a direction that depends on the approach, so a smooth
network can only approximate it, and its closed loop may settle on a point a little off the
set. An optional terminal regulator (`terminal`, e.g. the hover LQR) takes over inside
|g(x)| < `terminal_radii[1]`, blended smoothly, alone inside `terminal_radii[0]`; it makes the
landing set's neighbourhood attract every flight that gets there.
"""

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float, PRNGKeyArray

from ..models import Quadrotor
from ..ocp import PontryaginSystem
from ._features import costate_turned_back, features, turned_to_zero_yaw
from ._lqr import HoverLQR, hover_lqr

ACTIVATIONS: dict[str, Callable] = {"tanh": jnp.tanh, "gelu": jax.nn.gelu, "softplus": jax.nn.softplus,
                                     "silu": jax.nn.silu}
OUTPUTS = ("control", "costate")


class LearnedFeedback(eqx.Module):
    """u = pi(x) from an MLP on the yaw-free features of x.

    **Fields:**
    - `mlp`: `eqx.nn.MLP` from the 11 features to 4 (controls) or 12 (costates) outputs.
    - `feature_mean`, `feature_scale` (11,): input normalisation.
    - `output_mean`, `output_scale` (4,) or (12,): output normalisation.
    - `model`: the quadrotor the feedback was made for (hover control, Pontryagin's u*).
    - `output`: "control" or "costate".
    - `width`, `depth`, `activation`: the MLP's hyperparameters (kept to rebuild it from a file).
    - `terminal`: None, or a regulator blended in near the terminal set (see the module's docstring).
    - `terminal_radii`: (inner, outer) radii in |g(x)|_2 of the blend (the network's weight
      rises as a smoothstep from 0 at the inner to 1 at the outer radius).
    """

    mlp: eqx.nn.MLP
    feature_mean: Float[Array, " 11"]
    feature_scale: Float[Array, " 11"]
    output_mean: Float[Array, " p"]
    output_scale: Float[Array, " p"]
    model: Quadrotor
    output: str = eqx.field(static=True)
    width: int = eqx.field(static=True)
    depth: int = eqx.field(static=True)
    activation: str = eqx.field(static=True)
    terminal: HoverLQR | None = None
    terminal_radii: tuple[float, float] = eqx.field(static=True, default=(0.0, 0.0))

    def normalised_output(self, x: Float[Array, " 12"]) -> Float[Array, " p"]:
        """Return the MLP's raw output at x (what the training loss compares)."""
        mean, scale = jax.lax.stop_gradient((self.feature_mean, self.feature_scale))
        return self.mlp((features(x) - mean) / scale)

    def turned_output(self, x: Float[Array, " 12"]) -> Float[Array, " p"]:
        """Return the output in its units, in the axes turned to yaw 0."""
        mean, scale = jax.lax.stop_gradient((self.output_mean, self.output_scale))
        return mean + scale * self.normalised_output(x)

    def costate(self, x: Float[Array, " 12"]) -> Float[Array, " 12"]:
        """Return the network's costate lambda(x) in the original axes (costate networks only)."""
        if self.output != "costate":
            raise ValueError("a control network has no costate")
        return costate_turned_back(self.turned_output(x), x[8])

    def network_control(self, x: Float[Array, " 12"]) -> Float[Array, " 4"]:
        """Return the network's own control at x (without the terminal regulator), shape (4,)."""
        out = self.turned_output(x)
        if self.output == "control":
            return out
        return PontryaginSystem(self.model).optimal_control(turned_to_zero_yaw(x), out)

    def __call__(self, x: Float[Array, " 12"]) -> Float[Array, " 4"]:
        """Return the feedback control u = pi(x), shape (4,)."""
        u = self.network_control(x)
        if self.terminal is None:
            return u
        inner, outer = self.terminal_radii
        s = jnp.clip((jnp.linalg.norm(self.model.terminal_constraint(x)) - inner) / (outer - inner), 0.0, 1.0)
        weight = s * s * (3.0 - 2.0 * s)
        return weight * u + (1.0 - weight) * self.terminal(x)


def with_terminal_regulator(net: LearnedFeedback, radii: tuple[float, float],
                            regulator: HoverLQR | None = None) -> LearnedFeedback:
    """Return `net` with a terminal regulator (default: `hover_lqr(net.model)`) blended in
    between the radii (inner, outer) of |g(x)|_2; radii (0, 0) or None removes it."""
    fields = {f: getattr(net, f) for f in net.__dataclass_fields__}
    if radii is None or radii[1] <= 0:
        return LearnedFeedback(**{**fields, "terminal": None, "terminal_radii": (0.0, 0.0)})
    if not 0 <= radii[0] < radii[1]:
        raise ValueError(f"terminal radii must satisfy 0 <= inner < outer, got {radii}")
    regulator = hover_lqr(net.model) if regulator is None else regulator
    return LearnedFeedback(**{**fields, "terminal": regulator, "terminal_radii": (float(radii[0]), float(radii[1]))})


def make_feedback_network(
    x: Float[ArrayLike, "K 12"],
    targets: Float[ArrayLike, "K p"],
    *,
    key: PRNGKeyArray,
    output: str = "control",
    width: int = 128,
    depth: int = 3,
    activation: str = "tanh",
    model: Quadrotor | None = None,
) -> LearnedFeedback:
    """Return an untrained `LearnedFeedback` normalised by its training data.

    **Arguments:**
    - `x` (K, 12): training states; `targets` (K, p): the controls (p = 4) or the costates in the
      axes turned to yaw 0 (p = 12) at them (see `training_targets`).
    - `key`: the MLP's initialisation.
    - `output`, `width`, `depth` (hidden layers), `activation` (a name in `ACTIVATIONS`).
    - `model`: the quadrotor (default `Quadrotor()`).

    **Returns:** the network (per-component mean and standard deviation of the features and
    targets; a constant component gets scale 1).
    """
    if output not in OUTPUTS:
        raise ValueError(f"output must be one of {OUTPUTS}, got {output!r}")
    if activation not in ACTIVATIONS:
        raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}, got {activation!r}")
    feats = features(jnp.asarray(x))
    targets = jnp.asarray(targets)
    f_std, t_std = jnp.std(feats, axis=0), jnp.std(targets, axis=0)
    mlp = eqx.nn.MLP(feats.shape[1], targets.shape[1], width, depth, activation=ACTIVATIONS[activation],
                     key=key, dtype=feats.dtype)
    return LearnedFeedback(
        mlp=mlp,
        feature_mean=jnp.mean(feats, axis=0),
        feature_scale=jnp.where(f_std > 1e-8, f_std, 1.0),
        output_mean=jnp.mean(targets, axis=0),
        output_scale=jnp.where(t_std > 1e-8, t_std, 1.0),
        model=Quadrotor() if model is None else model,
        output=output,
        width=width,
        depth=depth,
        activation=activation,
    )


def training_targets(pairs: dict, output: str) -> Float[Array, "K p"]:
    """Return the targets of `make_feedback_network` from training pairs (`landing_jax.data.training_pairs`):
    the controls (K, 4), or the costates turned to yaw 0 (K, 12)."""
    if output == "control":
        return jnp.asarray(pairs["control"])
    if output == "costate":
        x, lam = jnp.asarray(pairs["x"]), jnp.asarray(pairs["costate"])
        return costate_turned_back(lam, -x[:, 8])
    raise ValueError(f"output must be one of {OUTPUTS}, got {output!r}")
