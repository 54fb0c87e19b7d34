"""Reading a saved equinox module into a skeleton built from shapes alone.

A saved network is read back into a module of the same structure (`eqx.tree_deserialise_leaves`).
Building that skeleton by calling the module's constructor initialises weights that the file
then replaces, each initialisation an eager JAX operation compiled on its first use in a
process; and reading the leaves into JAX arrays runs one more per array. For the t_f network
that was some 50 compiled operations, 2 to 6 s of every new process's first landing. Here the
constructor is only traced (`eqx.filter_eval_shape`), the leaves are read as NumPy arrays, and
they reach the device in one transfer, which compiles nothing.
"""

from collections.abc import Callable
from typing import IO, TypeVar

import equinox as eqx
import jax
import numpy as np

T = TypeVar("T")


def skeleton(make: Callable[[], T]) -> T:
    """Return what `make()` returns, its arrays replaced by NumPy zeros of their shapes and
    dtypes, without running it (it is traced once)."""
    shapes = eqx.filter_eval_shape(make)
    return jax.tree.map(lambda a: np.zeros(a.shape, a.dtype) if isinstance(a, jax.ShapeDtypeStruct) else a, shapes)


def read_leaves(f: IO[bytes], like: T) -> T:
    """Return `like` with its leaves read from `f` (as `eqx.tree_deserialise_leaves`), its
    arrays as JAX arrays."""
    arrays, rest = eqx.partition(eqx.tree_deserialise_leaves(f, like), eqx.is_array)
    return eqx.combine(jax.device_put(arrays), rest)
