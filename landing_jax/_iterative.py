"""The one shape of every batched loop in the library: init / step / terminate, and one driver.

As in optimistix's `AbstractIterativeSolver`, a method is an `eqx.Module` that holds its
options and says how to
- `init`: build its state, an `eqx.Module` whose array leaves all have the leading batch axis
  B. Everything a row needs (its mesh, its initial state, its budget) travels in the state,
  so that the driver can move rows between batches;
- `step`: advance every row that has not terminated by one iteration, and return the rows that
  have terminated unchanged (the driver relies on it);
- `terminate`: say which rows are done, (B,) bool.

`iterate` is the driver: it applies `step` until every row has terminated, moving the last
running rows into smaller batches (`compacting_while_loop`), since every trip costs the whole
batch. A method is batch-aware on purpose: decisions that would otherwise run both branches of
a vmapped `lax.cond` on every row (refresh a Jacobian that no row needs) are taken batch-wide
inside `step`, and the per-row work in it is vmapped.
"""

import abc
from collections.abc import Sequence
from typing import Any

import equinox as eqx
from jaxtyping import Array, Bool, PyTree

from ._compaction import compacting_while_loop


class AbstractBatchedIteration(eqx.Module):
    """A batched iterative method: `init`, `step` and `terminate` (see the module docstring).

    `problem` is what every row's iteration is about and is the same for all rows (a BVP, or a
    BVP and the solver of each continuation trial); it is never batched or compacted.
    """

    @abc.abstractmethod
    def init(self, problem: Any, *args: Any) -> PyTree:
        """Return the state before the first step; every array leaf has the batch axis first."""

    @abc.abstractmethod
    def step(self, problem: Any, state: PyTree) -> PyTree:
        """Return the state after one iteration of the rows that have not terminated (the
        others unchanged)."""

    @abc.abstractmethod
    def terminate(self, problem: Any, state: PyTree) -> Bool[Array, " B"]:
        """Return (B,) True for the rows that are done."""


def iterate(method: AbstractBatchedIteration, problem: Any, state: PyTree, sizes: Sequence[int] = ()) -> PyTree:
    """Return `state` after applying `method.step` until `method.terminate` holds on every row.

    **Arguments:**
    - `method`: the iterative method.
    - `problem`: passed to each of its calls, unbatched.
    - `state`: from `method.init`.
    - `sizes`: batch sizes, largest first, that the last running rows move to
      (`compacting_while_loop`); empty for a plain `lax.while_loop`.

    **Returns:**
    The final state, rows in their original order.
    """
    return compacting_while_loop(
        lambda s: ~method.terminate(problem, s), lambda s: method.step(problem, s), state, sizes
    )

