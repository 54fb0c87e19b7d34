"""The staircase factorisation and substitution as compiled CPU kernels (XLA FFI).

`_staircase_kernel.cc` does the elimination of `_staircase.factor` and the substitutions of
`_staircase.solve` for a whole batch in one call: in XLA's CPU backend the jnp/LAPACK version
is a `lax.scan` over the panels whose time is the dispatch of many small operations and LAPACK
calls, not arithmetic (docs/results.md, "Compiled kernels and host devices"). The factors have
the same layout (`StaircaseLU`), so either substitution works with either factorisation.

`pip install` compiles the kernel (`hatch_build.py`); without a C++ compiler it is left out
and `available()` is False, and the solvers use the jnp/LAPACK path, which is also the GPU path
and the one JAX differentiates (these calls have no derivative rules: the implicit derivatives
in `_implicit` never call them). The kernel runs in its caller's thread and makes no LAPACK
call, so it is safe on any number of host devices (`_lapack`'s hazard does not arise).
"""

import ctypes
import functools
from pathlib import Path

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

_LIBRARY = Path(__file__).with_name("_staircase_kernel.so")
_TARGETS = {"factor": "StaircaseFactor", "solve": "StaircaseSolve", "collocation": "StaircaseFactorCollocation"}
_SUFFIX = {jnp.dtype(jnp.float64): "F64", jnp.dtype(jnp.float32): "F32"}


@functools.cache
def _registered() -> bool:
    """Load the compiled library and register its targets with XLA, once; False if absent."""
    if not _LIBRARY.exists():
        return False
    try:
        library = ctypes.cdll.LoadLibrary(str(_LIBRARY))
    except OSError:
        return False
    for base in _TARGETS.values():
        for suffix in _SUFFIX.values():
            name = base + suffix
            jax.ffi.register_ffi_target(f"landing_jax_{name}", jax.ffi.pycapsule(getattr(library, name)),
                                        platform="cpu")
    return True


def available() -> bool:
    """Return whether the compiled kernels are installed and load."""
    return _registered()


def default_kernel(kernel: bool | str) -> bool:
    """Resolve `"auto"`: the kernels on a CPU backend when they are installed, else not."""
    if kernel == "auto":
        return jax.default_backend() == "cpu" and available()
    if not isinstance(kernel, bool):
        raise ValueError(f"staircase_kernel must be True, False or 'auto', not {kernel!r}")
    if kernel:
        _require()
    return kernel


def _require() -> None:
    if not _registered():
        raise RuntimeError(f"the compiled staircase kernels are not installed ({_LIBRARY} is missing); "
                           "reinstall landing_jax with a C++ compiler on PATH, or pass staircase_kernel=False")


def _target(kind: str, dtype) -> str:
    _require()
    dtype = jnp.dtype(dtype)
    if dtype not in _SUFFIX:
        raise TypeError(f"the staircase kernels take float32 or float64, not {dtype}")
    return f"landing_jax_{_TARGETS[kind]}{_SUFFIX[dtype]}"


def _factor_shapes(n_int: int, q_a: int, m: int, dtype) -> tuple[jax.ShapeDtypeStruct, ...]:
    """The shapes of one path's `StaircaseLU` fields, in their order."""
    return (
        jax.ShapeDtypeStruct((n_int, q_a + m, m), dtype),
        jax.ShapeDtypeStruct((n_int, q_a + m), jnp.int32),
        jax.ShapeDtypeStruct((n_int, m, m), dtype),
        jax.ShapeDtypeStruct((m, m), dtype),
        jax.ShapeDtypeStruct((m,), jnp.int32),
    )


def factor(blocks):
    """The fields of `_staircase.StaircaseLU` (panel_lu, panel_perm, upper_right, final_lu,
    final_perm) for one path's `JacobianBlocks`; under vmap the batch axes go to the kernel,
    which loops over them."""
    n_int, m = blocks.left.shape[-3], blocks.left.shape[-1]
    dtype = blocks.left.dtype
    shapes = _factor_shapes(n_int, blocks.bc_left.shape[-2], m, dtype)
    call = jax.ffi.ffi_call(_target("factor", dtype), shapes, vmap_method="broadcast_all")
    return call(blocks.bc_left, blocks.left, blocks.right, blocks.bc_right)


def factor_collocation(bc_left: Float[Array, "qa m"], jy: Float[Array, "N n n"], jp: Float[Array, "N n n_p"],
                       tau: Float[Array, " N"], bc_right: Float[Array, "qb m"]):
    """`factor`'s result for the collocation matrix of `_collocation.jacobian(...,
    exact_midpoint=False)`, built inside the kernel from the RHS Jacobians at the nodes (no
    block arrays in memory)."""
    n_nodes, n, n_p = jp.shape[-3], jy.shape[-1], jp.shape[-1]
    dtype = jy.dtype
    shapes = _factor_shapes(n_nodes - 1, bc_left.shape[-2], n + n_p, dtype)
    call = jax.ffi.ffi_call(_target("collocation", dtype), shapes, vmap_method="broadcast_all")
    return call(bc_left, jy, jp, tau, bc_right)


def solve(lu, b_left: Float[Array, " qa"], b_interior: Float[Array, "N-1 m"],
          b_right: Float[Array, " qb"]) -> Float[Array, "N m"]:
    """`_staircase.solve` of one path, by the kernel."""
    n_int, m = b_interior.shape[-2:]
    shape = jax.ShapeDtypeStruct((n_int + 1, m), b_interior.dtype)
    call = jax.ffi.ffi_call(_target("solve", b_interior.dtype), shape, vmap_method="broadcast_all")
    return call(lu.panel_lu, lu.panel_perm, lu.upper_right, lu.final_lu, lu.final_perm, b_left, b_interior, b_right)
