"""What a fresh large buffer costs on CPU: writing one of the size of the factors of 256 paths
on 101 nodes (295 MB), against reading one.

    python experiments/page_faults.py
    GLIBC_TUNABLES=glibc.malloc.hugetlb=1 python experiments/page_faults.py

Each jitted function writes (or only reads) a 256 x 100 x 60 x 24 float64 array; prints the best
of 7 runs in ms and GB/s. Writes land in a buffer XLA allocates afresh on every call, so they
pay a page fault per 4 kB page on first touch unless the allocator hands out huge pages (the
second command; `/usr/bin/time -f %R` in front of either counts the minor faults).
"""
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402

x = jnp.ones((256, 100, 60, 24))


def timeit(name, f):
    f = jax.jit(f)
    jax.block_until_ready(f(x))
    times = []
    for _ in range(7):
        t = time.perf_counter()
        jax.block_until_ready(f(x))
        times.append(time.perf_counter() - t)
    print(f"{name}: {min(times) * 1e3:.1f} ms ({x.nbytes / min(times) / 1e9:.1f} GB/s)", flush=True)


timeit("write zeros (jnp.zeros_like)", jnp.zeros_like)
timeit("write x * 2", lambda x: x * 2)
timeit("read only (jnp.sum(x + 1))", lambda x: jnp.sum(x + 1))
