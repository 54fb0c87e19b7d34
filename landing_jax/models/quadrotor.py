"""The quadrotor of the paper (section 2.2), with the parameters of its section 3.

State x = (p, v_b, eta, w_b) in R^12: inertial position (z up), body-frame velocity, Euler
angles (roll phi, pitch theta, yaw psi) and body angular rate. Control u = (T, tau_x, tau_y,
tau_z): total thrust and body torques. The model is singular at |theta| = pi/2 (the attitude
kinematics K(eta) has tan(theta) and sec(theta)).
"""

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Key

from ..ocp._problem import AbstractOptimalControlProblem
from ._trig import sincos

#: The paper's initial set S0: x, y in [-10, 10], z in [5, 100], v in [-0.5, 0.5]^3,
#: phi, theta in [-pi/4, pi/4], psi in [-pi, pi], w = 0. Rows: (low, high) per state component.
INITIAL_SET_BOUNDS = np.array(
    [[-10, 10], [-10, 10], [5, 100]]
    + [[-0.5, 0.5]] * 3
    + [[-np.pi / 4, np.pi / 4]] * 2
    + [[-np.pi, np.pi]]
    + [[0.0, 0.0]] * 3,
    dtype=np.float64,
)

STATE_NAMES = ("x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "p", "q", "r")


#: How the model computes sin and cos (`Quadrotor.trig`): fdlibm's polynomials, which XLA
#: vectorises (`_trig`), or `jnp.sin` and `jnp.cos`, which XLA's CPU backend computes by a libm
#: call per element. The same dynamics to rounding.
TRIG = {"polynomial": sincos, "libm": lambda x: (jnp.sin(x), jnp.cos(x))}


def rotation_earth_to_body(eta: Float[Array, " 3"], sincos=sincos) -> Float[Array, "3 3"]:
    """Return R(eta), the direction cosine matrix from Earth-fixed to body-fixed coordinates
    (`sincos`: one of `TRIG`)."""
    return _rotation(*sincos(eta))


def attitude_kinematics(eta: Float[Array, " 3"], sincos=sincos) -> Float[Array, "3 3"]:
    """Return K(eta) with eta' = K(eta) w_b (`sincos`: one of `TRIG`)."""
    return _kinematics(*sincos(eta))


# R and K from the sines and cosines of (phi, theta, psi), taken once for both: one site of
# sin and cos per evaluation of the dynamics, where the polynomials are code at every site
# (docs/history.md 24.3).
def _rotation(s, c):
    (sph, sth, sps), (cph, cth, cps) = s, c
    return jnp.array(
        [
            [cth * cps, cth * sps, -sth],
            [sth * cps * sph - sps * cph, sth * sps * sph + cps * cph, cth * sph],
            [sth * cps * cph + sps * sph, sth * sps * cph - cps * sph, cth * cph],
        ]
    )


def _kinematics(s, c):
    (sph, sth, _), (cph, cth, _) = s, c
    tth, sec = sth / cth, 1.0 / cth
    zero, one = jnp.zeros_like(sph), jnp.ones_like(sph)
    return jnp.array([[one, sph * tth, cph * tth], [zero, cph, -sph], [zero, sph * sec, cph * sec]])


def skew(w: Float[Array, " 3"]) -> Float[Array, "3 3"]:
    """Return S(w) with S(w) v = -w x v."""
    p, q, r = w
    zero = jnp.zeros_like(p)
    return jnp.array([[zero, r, -q], [-r, zero, p], [q, -p, zero]])


class Quadrotor(AbstractOptimalControlProblem):
    """Optimal landing of a quadrotor: cost = integral of 1 + |u - u_d|^2, u_d = (m g, 0, 0, 0);
    terminal set p = v_b = w_b = 0, phi = theta = 0 (yaw free).

    `mass` and `inertia` are array fields, so solutions can be differentiated with respect to
    them. `arm_length` (l) and `torque_coefficient` (c) enter only the rotor map u = E F; the
    paper gives no values, so these defaults are typical of a 2 kg quadrotor (l = 0.2 m, and
    c = d / b = 3.232e-7 / 2.9842e-5 from the drag and thrust factors commonly quoted with the
    paper's inertia values). `trig` says how sin and cos are computed (`TRIG`): "polynomial"
    (the default: 0.75x and 0.84x the time of "libm" at batch 256, docs/history.md 24.3) or
    "libm".
    """

    mass: Float[Array, ""]
    inertia: Float[Array, " 3"]
    gravity: float = eqx.field(static=True)
    arm_length: float = eqx.field(static=True)
    torque_coefficient: float = eqx.field(static=True)
    n_state: int = eqx.field(static=True, default=12)
    n_control: int = eqx.field(static=True, default=4)
    n_terminal: int = eqx.field(static=True, default=11)
    control_affine_quadratic: bool = eqx.field(static=True, default=True)
    trig: str = eqx.field(static=True, default="polynomial")
    linear_terminal_constraint: ClassVar[bool] = True  # g selects components of x

    def __init__(
        self,
        mass: float = 2.0,
        inertia=(1.2416, 1.2416, 2.4832),
        gravity: float = 9.81,
        arm_length: float = 0.2,
        torque_coefficient: float = 3.232e-7 / 2.9842e-5,
        trig: str = "polynomial",
    ):
        if trig not in TRIG:
            raise ValueError(f"Quadrotor.trig must be one of {sorted(TRIG)}, not {trig!r}")
        self.trig = trig
        self.mass = jnp.asarray(mass, dtype=float)
        self.inertia = jnp.asarray(inertia, dtype=float)
        self.gravity = float(gravity)
        self.arm_length = float(arm_length)
        self.torque_coefficient = float(torque_coefficient)

    def with_trig(self, trig: str) -> "Quadrotor":
        """Return this model with sin and cos computed as `trig` says (`TRIG`), its arrays as
        they are (dtype, tracers)."""
        new = Quadrotor(gravity=self.gravity, arm_length=self.arm_length,
                        torque_coefficient=self.torque_coefficient, trig=trig)
        return eqx.tree_at(lambda m: (m.mass, m.inertia), new, (self.mass, self.inertia))

    def hover_control(self) -> Float[Array, " 4"]:
        """Return u_d = (m g, 0, 0, 0), the control that balances gravity."""
        return jnp.array([self.mass * self.gravity, 0.0, 0.0, 0.0])

    def dynamics(self, x, u):
        v, eta, w = x[3:6], x[6:9], x[9:12]
        sin, cos = TRIG[self.trig](eta)
        rot = _rotation(sin, cos)
        gravity = jnp.array([0.0, 0.0, self.gravity], dtype=x.dtype)
        thrust = jnp.zeros(3, dtype=x.dtype).at[2].set(u[0])
        p_dot = rot.T @ v
        v_dot = skew(w) @ v - rot @ gravity + thrust / self.mass
        eta_dot = _kinematics(sin, cos) @ w
        w_dot = (skew(w) @ (self.inertia * w) + u[1:]) / self.inertia
        return jnp.concatenate([p_dot, v_dot, eta_dot, w_dot])

    def running_cost(self, x, u):
        du = u - self.hover_control().astype(u.dtype)
        return 1.0 + jnp.dot(du, du)

    def terminal_constraint(self, x):
        return jnp.concatenate([x[0:6], x[6:8], x[9:12]])

    def terminal_state(self):
        return jnp.zeros(self.n_state)

    def reference_control(self, x):
        return self.hover_control().astype(x.dtype)

    def rotated_about_vertical(
        self, x: Float[Array, "*batch 12"], lam: Float[Array, "*batch 12"], angle: Float[Array, "*batch"]
    ) -> tuple[Float[Array, "*batch 12"], Float[Array, "*batch 12"]]:
        """Return (x, lambda) seen from Earth axes turned by `angle` about the vertical.

        Dynamics, cost and terminal set are invariant under this map (position turned, yaw
        shifted by `angle`; body-frame velocity, roll, pitch, body rates unchanged), so it maps
        extremals to extremals of the same cost. The costate turns with the position (an
        orthogonal map) and is not shifted. An angle of 2 pi k only shifts the yaw.
        """
        turn = angle - 2 * jnp.pi * jnp.round(angle / (2 * jnp.pi))  # exact for multiples of 2 pi
        c, s = jnp.cos(turn)[..., None], jnp.sin(turn)[..., None]

        def turn_xy(a):
            xy = jnp.concatenate([c * a[..., :1] - s * a[..., 1:2], s * a[..., :1] + c * a[..., 1:2]], -1)
            return jnp.concatenate([xy, a[..., 2:]], axis=-1)

        return turn_xy(x).at[..., 8].add(angle), turn_xy(lam)

    def rotor_matrix(self) -> Float[Array, "4 4"]:
        """Return E with u = E F for rotor thrusts F = (F1, F2, F3, F4)."""
        arm, c = self.arm_length, self.torque_coefficient
        return jnp.array([[1, 1, 1, 1], [0, arm, 0, -arm], [-arm, 0, arm, 0], [c, -c, c, -c]], dtype=float)

    def rotor_thrusts(self, u: Float[Array, "*batch 4"]) -> Float[Array, "*batch 4"]:
        """Return F = E^-1 u, the individual rotor thrusts, for controls of shape (..., 4).

        E's inverse in closed form (no LAPACK call: a compiled program that holds one cannot be
        reloaded from a cache before LAPACK's handlers are registered, and batched LAPACK calls
        running at once can deadlock XLA's CPU backend): with s = u1, t = u4 / c, the sums
        F1 + F3 = (s + t) / 2 and F2 + F4 = (s - t) / 2, and the differences F3 - F1 = u3 / l,
        F2 - F4 = u2 / l."""
        arm, c = self.arm_length, self.torque_coefficient
        u1, u2, u3, u4 = (u[..., i] for i in range(4))
        odd, even = 0.5 * (u1 + u4 / c), 0.5 * (u1 - u4 / c)
        d31, d24 = u3 / arm, u2 / arm
        return jnp.stack([0.5 * (odd - d31), 0.5 * (even + d24), 0.5 * (odd + d31), 0.5 * (even - d24)], axis=-1)


def sample_initial_states(key: Key[Array, ""], n: int, bounds: np.ndarray = INITIAL_SET_BOUNDS):
    """Return n initial states drawn uniformly from the box `bounds` (default: the paper's S0), shape (n, 12)."""
    low, high = jnp.asarray(bounds[:, 0]), jnp.asarray(bounds[:, 1])
    return low + (high - low) * jax.random.uniform(key, (n, bounds.shape[0]), dtype=low.dtype)


def in_initial_set(x0, bounds: np.ndarray = INITIAL_SET_BOUNDS, atol: float = 1e-9):
    """Return a boolean per state (shape x0.shape[:-1]): whether it lies in the box `bounds`."""
    x0 = jnp.asarray(x0)
    return jnp.all((x0 >= bounds[:, 0] - atol) & (x0 <= bounds[:, 1] + atol), axis=-1)
