"""sin and cos of float64 angles as polynomials that XLA fuses and vectorises.

Why: XLA's CPU backend computes `jnp.sin` and `jnp.cos` by a call into libm per element
(`__sincos_fma`, `__sin_fma`, `__cos_fma`), which no fusion vectorises: in a `perf` profile of
the fast path's front program they held 16% of the samples (docs/history.md 24). The
quadrotor's dynamics, its costate equations and their Jacobians take sin and cos of the Euler
angles at every node, many times over. Here they are fdlibm's kernels on [-pi/4, pi/4] (the
FreeBSD `k_sin.c` and `k_cos.c` polynomials), after a Cody-Waite reduction by pi/2 in three
parts: multiplies, adds and selects only.

Accuracy: within 1 ulp or so of libm for |x| < 2^19 pi/2, where every product k * (part of
pi/2) is exact (tested against NumPy); beyond that the reduction loses digits gradually.
NaN and inf give NaN, as libm does. Other dtypes than float64 (the float32 path, for a GPU)
use `jnp.sin` and `jnp.cos`.

The derivative is a `custom_jvp` on the pair (d sin = cos dx, d cos = -sin dx), so that every
derivative order reuses these polynomials rather than tracing through the range reduction.
"""

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

# pi/2 in three parts of 33 bits, and 2/pi (fdlibm's e_rem_pio2.c)
_PIO2_1 = 1.57079632673412561417e00
_PIO2_2 = 6.07710050630396597660e-11
_PIO2_3 = 2.02226624871116645580e-21
_INVPIO2 = 6.36619772367581382433e-01
# k_sin.c and k_cos.c: minimax polynomials on [-pi/4, pi/4]
_S = (-1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04,
      2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10)
_C = (4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05,
      -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11)


def _kernel_sin(x):
    z = x * x
    r = _S[1] + z * (_S[2] + z * (_S[3] + z * (_S[4] + z * _S[5])))
    return x + z * x * (_S[0] + z * r)


def _kernel_cos(x):
    z = x * x
    w = z * z
    r = z * (_C[0] + z * (_C[1] + z * _C[2])) + w * w * (_C[3] + z * (_C[4] + z * _C[5]))
    hz = 0.5 * z
    w = 1.0 - hz
    return w + (((1.0 - w) - hz) + z * r)


@jax.custom_jvp
def sincos(x: Float[Array, "*shape"]) -> tuple[Float[Array, "*shape"], Float[Array, "*shape"]]:
    """Return (sin x, cos x), elementwise (see the module docstring).

    **Arguments:**
    - `x`: angles in radians, any shape.

    **Returns:**
    The pair (sin x, cos x), each of x's shape and dtype.
    """
    x = jnp.asarray(x)
    if x.dtype != jnp.float64:
        return jnp.sin(x), jnp.cos(x)
    k = jnp.round(x * _INVPIO2)
    # |x| <= pi/4 as it is (exact, and the sign of zero kept)
    r = jnp.where(k == 0.0, x, ((x - k * _PIO2_1) - k * _PIO2_2) - k * _PIO2_3)
    s, c = jnp.where(r == 0.0, r, _kernel_sin(r)), _kernel_cos(r)  # sin(-0) = -0
    quadrant = k - 4.0 * jnp.floor(0.25 * k)  # k mod 4, in 0 ... 3
    swap = (quadrant == 1.0) | (quadrant == 3.0)
    sin = jnp.where(swap, c, s)
    cos = jnp.where(swap, s, c)
    sin = jnp.where(quadrant >= 2.0, -sin, sin)
    cos = jnp.where((quadrant == 1.0) | (quadrant == 2.0), -cos, cos)
    return sin, cos


@sincos.defjvp
def _sincos_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    s, c = sincos(x)
    return (s, c), (c * dx, -s * dx)
