"""A linear-quadratic regulator about hover at the landing pad: a feedback with a known answer.

Linearising x' = f(x, u) at the terminal state (x = 0, yaw 0) and the reference control u_d
(hover) gives x' = A dx + B du. The yaw is free at landing and enters the linear dynamics not
at all (it multiplies the velocity, zero at hover), so it is dropped from the regulated state.
The gain K = R^-1 B^T P comes from the continuous algebraic Riccati equation, solved through the
stable invariant subspace of the Hamiltonian matrix (NumPy, once, when the regulator is made).
The feedback turns the state to yaw 0 first (`Quadrotor.rotated_about_vertical`: the body-frame
control is unchanged by the turn), so it holds whatever the yaw.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from ..ocp import AbstractOptimalControlProblem
from ._features import turned_to_zero_yaw


def care(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Return the stabilising solution P of A^T P + P A - P B R^-1 B^T P + Q = 0 (NumPy), from
    the n eigenvectors of the Hamiltonian matrix with negative real parts."""
    n = a.shape[0]
    r_inv = np.linalg.inv(r)
    ham = np.block([[a, -b @ r_inv @ b.T], [-q, -a.T]])
    values, vectors = np.linalg.eig(ham)
    stable = vectors[:, values.real < 0]
    if stable.shape[1] != n:
        raise ValueError("the Hamiltonian matrix has eigenvalues on the imaginary axis: no stabilising solution")
    p = np.real(stable[n:] @ np.linalg.inv(stable[:n]))
    return 0.5 * (p + p.T)


class HoverLQR(eqx.Module):
    """u = u_d - K (x - 0) on the state turned to yaw 0 with the yaw left out.

    **Fields:** `model` (its reference control u_d), `gain` K (m, n) with a zero yaw column.
    """

    model: AbstractOptimalControlProblem
    gain: Float[Array, "m n"]

    def __call__(self, x: Float[Array, " n"]) -> Float[Array, " m"]:
        xt = turned_to_zero_yaw(x)
        return self.model.reference_control(x) - self.gain @ xt


def hover_lqr(
    model: AbstractOptimalControlProblem,
    state_weight: Float[ArrayLike, " n"] | None = None,
    control_weight: Float[ArrayLike, " m"] | None = None,
    free: tuple[int, ...] = (8,),
) -> HoverLQR:
    """Return the `HoverLQR` of `model` linearised at its terminal state and reference control.

    **Arguments:**
    - `model`: e.g. `Quadrotor()`.
    - `state_weight`: diagonal Q (n,) (default ones); the `free` components get no weight.
    - `control_weight`: diagonal R (m,) (default ones: the paper's |u - u_d|^2).
    - `free`: state components left out of the regulated state (default the yaw, 8).

    **Returns:** the regulator, stabilising for the linearisation (checked: ValueError if not).
    """
    x_end = jnp.asarray(model.terminal_state(), dtype=float)
    u_ref = model.reference_control(x_end)
    a, b = jax.jacfwd(model.dynamics, argnums=(0, 1))(x_end, u_ref)
    a, b = np.asarray(a), np.asarray(b)
    n = a.shape[0]
    keep = np.array([i for i in range(n) if i not in free])
    q = np.ones(n) if state_weight is None else np.asarray(state_weight, dtype=float)
    r = np.ones(b.shape[1]) if control_weight is None else np.asarray(control_weight, dtype=float)
    ak, bk = a[np.ix_(keep, keep)], b[keep]
    p = care(ak, bk, np.diag(q[keep]), np.diag(r))
    k_reduced = np.diag(1.0 / r) @ bk.T @ p
    if np.max(np.linalg.eigvals(ak - bk @ k_reduced).real) >= 0:
        raise ValueError("the regulator does not stabilise the linearisation")
    gain = np.zeros((b.shape[1], n))
    gain[:, keep] = k_reduced
    return HoverLQR(model, jnp.asarray(gain))
