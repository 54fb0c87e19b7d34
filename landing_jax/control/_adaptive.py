"""A thrust-adaptive wrapper: any quadrotor feedback made robust to an unknown mass.

A state feedback u = pi(x) learned (or designed) for a quadrotor of mass m acts on a plant of
mass m_p through the body vertical acceleration only: v_z' = a(x) + T / m_p, where a(x) (the
Coriolis and gravity terms) does not depend on the mass and the torques' effect does not
either. If the thrust the feedback asks for is scaled by m_p / m, the plant's translational
motion is exactly the one the feedback was made for. The wrapper estimates beta = 1 / m_p
online, from the body vertical velocity alone (no acceleration is measured):

    observer:    v_hat'    = a(x) + beta_hat T + l (v_z - v_hat)
    adaptation:  beta_hat' = gamma (v_z - v_hat) T

With e = v_z - v_hat and b = beta - beta_hat, V = e^2 / 2 + b^2 / (2 gamma) has
V' = -l e^2 <= 0; since T stays near the hover thrust (never zero in a landing), the estimate
converges: linearised at a thrust T, e and b obey s^2 + l s + gamma T^2 = 0. The defaults
(l = 24 /s, gamma = 0.36, with beta in 1/kg, thrust in N and time in s) give a natural
frequency of about 12 rad/s and a damping near 1 at the 2 kg hover thrust (19.6 N): a mass
error is learned within a few tenths of a second. They were chosen on training-side states
only (`experiments/control/adaptive_gains.py`, docs/control.md). The applied thrust is
T = T_pi (1 / m) / beta_hat, beta_hat clipped to [1/(2m), 2/m] so that a transient never asks
for a non-physical scale. The simulation has no sensor noise: a real observer's bandwidth is
bounded by it, and a slower one (l = 8, gamma = 0.04) lands fewer flights (docs/control.md).

The controller never reads the plant's mass: everything it uses is x, its own state
(v_hat, beta_hat) and its own model's mass m.
"""

from collections.abc import Callable

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from ..models import Quadrotor
from ._dynamic import AbstractDynamicFeedback

# body-frame vertical velocity in the quadrotor's state, and the thrust in its control
_VZ, _THRUST = 5, 0


class MassAdaptiveFeedback(AbstractDynamicFeedback):
    """`feedback` (u = pi(x), made for `model`) with its thrust scaled by an online estimate of
    the plant's mass (see the module's docstring). State s = (v_hat, beta_hat).

    **Fields:**
    - `feedback`: the state feedback x (12,) -> u (4,), e.g. a `LearnedFeedback`.
    - `model`: the quadrotor the feedback was made for (its mass is the estimate's start).
    - `observer_gain`: l [1/s] (24).
    - `adaptation_gain`: gamma (0.36; beta in 1/kg, thrust in N, time in s).
    """

    feedback: Callable
    model: Quadrotor
    observer_gain: float = eqx.field(static=True, default=24.0)
    adaptation_gain: float = eqx.field(static=True, default=0.36)

    def init(self, x0: Float[Array, " 12"]) -> Float[Array, " 2"]:
        return jnp.stack([x0[_VZ], 1.0 / self.model.mass]).astype(x0.dtype)

    def thrust_scale(self, s: Float[Array, " 2"]) -> Float[Array, ""]:
        """Return the factor m_hat / m that the feedback's thrust is multiplied by."""
        beta_model = 1.0 / self.model.mass
        return beta_model / jnp.clip(s[1], 0.5 * beta_model, 2.0 * beta_model)

    @staticmethod
    def estimated_mass(s: Float[ArrayLike, "*batch 2"]) -> Float[Array, "*batch"]:
        """Return the plant's mass as the controller estimates it, 1 / beta_hat (e.g. of
        `Flights.controller_state`)."""
        return 1.0 / jnp.asarray(s)[..., 1]

    def control(self, x: Float[Array, " 12"], s: Float[Array, " 2"]) -> Float[Array, " 4"]:
        u = self.feedback(x)
        return u.at[_THRUST].multiply(self.thrust_scale(s))

    def rate(self, x: Float[Array, " 12"], s: Float[Array, " 2"], u: Float[Array, " 4"]) -> Float[Array, " 2"]:
        v_hat, beta_hat = s[0], s[1]
        thrust = u[_THRUST]
        # the model's own v_z' minus its thrust term: a(x), which no mass enters
        a = self.model.dynamics(x, u)[_VZ] - thrust / self.model.mass
        error = x[_VZ] - v_hat
        return jnp.stack([a + beta_hat * thrust + self.observer_gain * error,
                          self.adaptation_gain * error * thrust])
