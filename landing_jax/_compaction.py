"""A batched `lax.while_loop` that moves its last running rows into smaller batches.

Why: a vmapped loop runs until its slowest row is done, and every trip costs the whole batch.
In the adaptive march the rows need 7 to 60 trips (median about 17), so most trips of a plain
loop are spent on rows that have already finished. Here the loop runs on the full batch while
more than `sizes[0]` rows are running, then gathers the running rows into a batch of that
size and carries on there, and so on down the ladder; the rows are scattered back at the end.
Shapes stay static (each level is its own traced loop body).
"""

from collections.abc import Callable, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import lax
from jaxtyping import Array, Bool, PyTree


def compacting_while_loop(
    running: Callable[[PyTree], Bool[Array, " B"]],
    body: Callable[[PyTree], PyTree],
    state: PyTree,
    sizes: Sequence[int] = (),
) -> PyTree:
    """Return the state after applying `body` until no row of it is `running`.

    Every leaf of `state` has the leading batch axis B. `body` must work on any batch size and
    leave the rows that are not running unchanged (the usual masked update), so that the
    result equals `lax.while_loop(lambda s: jnp.any(running(s)), body, state)`. `sizes` are the
    batch sizes to compact to, largest first; sizes not below the current batch are skipped.
    """
    batch = jax.tree_util.tree_leaves(state)[0].shape[0]
    sizes = [k for k in sizes if 0 < k < batch]
    if not sizes:
        return lax.while_loop(lambda s: jnp.any(running(s)), body, state)
    size, rest = sizes[0], sizes[1:]
    state = lax.while_loop(lambda s: jnp.sum(running(s)) > size, body, state)
    # The running rows first (stable order), padded with finished ones, which stay unchanged.
    idx = jnp.argsort(~running(state), stable=True)[:size]
    sub = jax.tree_util.tree_map(lambda a: a[idx], state)
    sub = compacting_while_loop(running, body, sub, rest)
    return jax.tree_util.tree_map(lambda full, part: full.at[idx].set(part), state, sub)


def compaction_sizes(batch: int, fractions: Sequence[float], smallest: int = 1) -> tuple[int, ...]:
    """Return the sub-batch sizes round(f * batch) for each fraction, descending, leaving out
    those below `smallest` (a loop on a few rows is not worth another traced body).
    """
    sizes = {int(round(f * batch)) for f in fractions}
    return tuple(sorted((k for k in sizes if k >= max(1, smallest)), reverse=True))


class Compaction(eqx.Module):
    """Where a batched loop moves its last running rows into smaller batches: sub-batches of
    round(f * B) rows for each of `fractions`, none below `min_rows` (a loop body on a few rows
    costs more compile time than it saves run time). An execution choice: answers do not
    depend on it."""

    fractions: tuple[float, ...] = eqx.field(static=True, default=(0.25,))
    min_rows: int = eqx.field(static=True, default=8)

    def sizes(self, batch: int) -> tuple[int, ...]:
        """The sub-batch sizes of a loop over `batch` rows, largest first."""
        return compaction_sizes(batch, self.fractions, self.min_rows)
