"""Independent calls run at once in host threads, so that one device's programs fill every core.

Why: on XLA's CPU backend one program keeps about one and a half of two cores busy in its
batched phases and one core in its long tails (the last rows of a loop, a fallback sub-batch,
the host work between stages). Two programs running at once on the same device overlap those
tails (docs/results.md, "Concurrent sub-batches"). Threads are enough: JAX dispatch is
thread-safe, a running program releases the GIL, and concurrent first calls of one jitted
function compile it once.
"""

from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

T = TypeVar("T")
R = TypeVar("R")


def map_concurrently(fn: Callable[[T], R], items: Iterable[T], workers: int) -> list[R]:
    """Return `[fn(item) for item in items]`, with up to `workers` calls running at once.

    `fn` must be safe to call from several threads at once (calls of jit-compiled JAX
    functions are). The results are in the order of `items`; where calls raise, the exception
    of the earliest such item is raised here, after the running calls end. With `workers` <= 1
    or a single item, the calls run one after the other in the calling thread.
    """
    items = list(items)
    if workers <= 1 or len(items) <= 1:
        return [fn(item) for item in items]
    with ThreadPoolExecutor(max_workers=min(workers, len(items))) as pool:
        return list(pool.map(fn, items))
