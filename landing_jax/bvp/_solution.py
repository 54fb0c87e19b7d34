"""The result of a batched BVP solve."""

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from .._status import Status
from ._mesh import hermite_evaluate
from ._staircase import StaircaseLU


class BVPSolution(eqx.Module):
    """Solutions of a batch of B two-point BVPs on per-path meshes of N nodes.

    `status` holds a `Status` code per path; `success` is `status == Status.SUCCESS`, which
    requires Newton convergence, the RMS collocation residual (`error`) below tolerance, the
    boundary residual below tolerance and finite values. `lu` is the last factorised Newton
    matrix, reusable as a chord matrix for a nearby problem on the same mesh.
    """

    tau: Float[Array, "B N"]
    y: Float[Array, "B N n"]
    p: Float[Array, "B n_p"]
    f: Float[Array, "B N n"]
    status: Int[Array, " B"]
    iterations: Int[Array, " B"]
    jacobians: Int[Array, " B"]
    mesh_refinements: Int[Array, " B"]
    error: Float[Array, " B"]
    rms_residuals: Float[Array, "B N-1"]
    bc_residual: Float[Array, " B"]
    newton_residual: Float[Array, " B"]
    lu: StaircaseLU

    @property
    def success(self) -> Bool[Array, " B"]:
        return self.status == Status.SUCCESS

    def evaluate(self, t: Float[Array, "*B M"]) -> Float[Array, "B M n"]:
        """Return the solutions' C1 cubic interpolant at t in [0, 1] (shape (M,) or (B, M))."""
        t = jnp.broadcast_to(jnp.asarray(t, self.tau.dtype), self.tau.shape[:1] + jnp.shape(t)[-1:])
        return jax.vmap(lambda tau, y, f, s: hermite_evaluate(tau, y, f, s)[0])(
            self.tau, self.y, self.f, t
        )
