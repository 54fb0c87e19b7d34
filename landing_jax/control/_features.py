"""The quadrotor's yaw symmetry as network features: every state seen from axes turned to yaw 0.

Dynamics, cost and terminal set are invariant under a turn of the Earth axes about the vertical
(`Quadrotor.rotated_about_vertical`): the position turns, the yaw shifts, and the body-frame
velocity, attitude angles phi and theta, body rates and the control are unchanged. So the
optimal feedback of x equals that of x turned to yaw 0, and a network that only sees states
with yaw 0 never has to learn the yaw. The costate turns like the position (and its yaw
component is unchanged), so a costate computed in the turned axes is turned back by the
opposite angle.
"""

import jax.numpy as jnp
from jaxtyping import Array, Float


def _turn_xy(a: Float[Array, "*batch 12"], angle: Float[Array, "*batch"]) -> Float[Array, "*batch 12"]:
    c, s = jnp.cos(angle)[..., None], jnp.sin(angle)[..., None]
    xy = jnp.concatenate([c * a[..., :1] - s * a[..., 1:2], s * a[..., :1] + c * a[..., 1:2]], -1)
    return jnp.concatenate([xy, a[..., 2:]], axis=-1)


def turned_to_zero_yaw(x: Float[Array, "*batch 12"]) -> Float[Array, "*batch 12"]:
    """Return x seen from Earth axes turned by -psi (the same map as
    `Quadrotor.rotated_about_vertical(x, lam, -psi)`): the position turned, the yaw 0."""
    return _turn_xy(x, -x[..., 8]).at[..., 8].set(0.0)


def costate_turned_back(lam: Float[Array, "*batch 12"], psi: Float[Array, "*batch"]) -> Float[Array, "*batch 12"]:
    """Return the costate in the original axes from the costate `lam` computed at the state
    turned to yaw 0 (the inverse turn, by +psi)."""
    return _turn_xy(lam, psi)


#: The components of a state turned to yaw 0 that a network sees (all but the yaw, always 0).
FEATURES = (0, 1, 2, 3, 4, 5, 6, 7, 9, 10, 11)


def features(x: Float[Array, "*batch 12"]) -> Float[Array, "*batch 11"]:
    """Return the 11 yaw-free features of x: x turned to yaw 0, the yaw left out."""
    return turned_to_zero_yaw(x)[..., jnp.array(FEATURES)]
