"""Tiny dense linear algebra written in jnp (no LAPACK call), for 4x4-sized systems in hot paths.

Why not `jnp.linalg.solve`: each call is a batched LAPACK custom call with a per-matrix cost of
several microseconds, and independent batched LAPACK calls in one XLA CPU program can deadlock.
"""

import jax.numpy as jnp
from jaxtyping import Array, Float


def spd_solve(a: Float[Array, "k k"], b: Float[Array, " k *rest"]) -> Float[Array, " k *rest"]:
    """Solve a x = b for symmetric positive definite `a` by an unrolled Cholesky factorisation.

    Returns x with the shape of b. k must be small (the loop is unrolled at trace time).
    """
    k = a.shape[0]
    lower = [[None] * k for _ in range(k)]
    for j in range(k):
        s = a[j, j] - sum(lower[j][i] ** 2 for i in range(j))
        lower[j][j] = jnp.sqrt(s)
        for r in range(j + 1, k):
            lower[r][j] = (a[r, j] - sum(lower[r][i] * lower[j][i] for i in range(j))) / lower[j][j]
    y = []
    for r in range(k):
        y.append((b[r] - sum(lower[r][i] * y[i] for i in range(r))) / lower[r][r])
    x = [None] * k
    for r in reversed(range(k)):
        x[r] = (y[r] - sum(lower[i][r] * x[i] for i in range(r + 1, k))) / lower[r][r]
    return jnp.stack(x)
