"""How the staircase systems of Newton's iterations are solved on this machine: solver objects.

As lineax passes a linear solver object rather than flags, `CollocationSolver` takes one of:

- `KernelStaircase`: the compiled CPU kernels (`_kernel`). One call per batch builds the
  collocation blocks from the node Jacobians and factorises them; no LAPACK call, so it is safe
  when several programs run at once. The CPU default where the kernels are installed.
- `LapackStaircase`: the jnp/LAPACK elimination (`_staircase`), the portable one (GPU, or a
  CPU without the kernels). With `chunked=True` its batched LAPACK calls hold a few matrices
  each, which a CPU needs when several programs run at once (`_lapack`: whole-batch calls
  then deadlock).

Both say how many rows a refresh computes at a time (`update_chunk`): a Newton iteration
refreshes the Jacobians of the rows that ask for one only, a few at a time on a CPU
(`landing_jax._chunked.update_rows`); None computes the whole batch and keeps the old factors
where not asked for (a GPU's parallelism). The answers agree to rounding whichever is used.
`default_staircase()` picks one from the machine.
"""

import abc
import functools

import equinox as eqx
import jax
from jaxtyping import Array, Float

from . import _collocation as colloc
from . import _kernel
from . import _staircase as staircase


class AbstractStaircase(eqx.Module):
    """Factorises and solves one path's staircase Newton matrix (vmapped over a batch)."""

    update_chunk: eqx.AbstractVar[int | None]

    @abc.abstractmethod
    def factor(self, bvp, tau, y, p, args, res: colloc.Residual, exact_midpoint: bool) -> staircase.StaircaseLU:
        """Return the factorised collocation Jacobian of one path at (y, p)."""

    @abc.abstractmethod
    def solve(self, lu: staircase.StaircaseLU, b_left: Float[Array, " qa"], b_interior: Float[Array, "N-1 m"],
              b_right: Float[Array, " qb"]) -> Float[Array, "N m"]:
        """Return z solving the factorised system for one right-hand side."""


class KernelStaircase(AbstractStaircase):
    """The compiled CPU kernels (`landing_jax.bvp._kernel`); `update_chunk` rows per refresh."""

    update_chunk: int | None = eqx.field(static=True, default=4)

    def factor(self, bvp, tau, y, p, args, res, exact_midpoint):
        if exact_midpoint:
            return staircase.factor(colloc.jacobian(bvp, tau, y, p, args, res, True), kernel=True)
        return staircase.factor_collocation(bvp, tau, y, p, args)

    def solve(self, lu, b_left, b_interior, b_right):
        return staircase.solve(lu, b_left, b_interior, b_right, kernel=True)


class LapackStaircase(AbstractStaircase):
    """The jnp/LAPACK elimination; `chunked`: LAPACK calls of a few matrices each (needed on a
    CPU where several programs run at once); `update_chunk` rows per refresh (None: all)."""

    update_chunk: int | None = eqx.field(static=True, default=None)
    chunked: bool = eqx.field(static=True, default=False)

    def factor(self, bvp, tau, y, p, args, res, exact_midpoint):
        return staircase.factor(colloc.jacobian(bvp, tau, y, p, args, res, exact_midpoint), self.chunked)

    def solve(self, lu, b_left, b_interior, b_right):
        return staircase.solve(lu, b_left, b_interior, b_right, chunked=self.chunked)


@functools.cache
def default_staircase(concurrent: bool = False) -> AbstractStaircase:
    """Return the staircase solver for this machine's default backend: on a CPU the kernels
    where they load (else LAPACK, `chunked` where several programs run at once, `concurrent`),
    4 rows per refresh; elsewhere LAPACK on whole batches."""
    if jax.default_backend() != "cpu":
        return LapackStaircase()
    if _kernel.available():
        return KernelStaircase(update_chunk=4)
    return LapackStaircase(update_chunk=4, chunked=concurrent)
