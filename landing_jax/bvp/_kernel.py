"""The staircase factorisation and substitution as compiled CPU kernels (XLA FFI).

`_staircase_kernel.cc` does the elimination of `_staircase.factor` and the substitutions of
`_staircase.solve` for a whole batch in one call: in XLA's CPU backend the jnp/LAPACK version
is a `lax.scan` over the panels whose time is the dispatch of many small operations and LAPACK
calls, not arithmetic (docs/history.md, 1.8 "Compiled kernels"). The factors have
the same layout (`StaircaseLU`), so either substitution works with either factorisation.

`pip install` compiles the kernel (`hatch_build.py`, which runs `_kernel_build`); without a C++ compiler it is left out
and `available()` is False, and the solvers use the jnp/LAPACK path, which is also the GPU path
and the one JAX differentiates (these calls have no derivative rules: the implicit derivatives
in `_implicit` never call them). The kernel runs in its caller's thread and makes no LAPACK
call, so it is safe on any number of host devices (`_lapack`'s hazard does not arise).

The library is loaded only if its build record (`_staircase_kernel.json`, written by the build)
vouches for it: the library is the one the build made, its source is the `.cc` beside it (when
that is there), and it was compiled against the jaxlib this process runs (the XLA FFI ABI). A
record beside the library rather than a string inside it: it is read without loading the
library, which a process cannot unload (and dlopen hands back for the same path even after a
rebuild), and it holds the library's own hash, so a library and a record that part ways are
caught. Where the record says the library was built in place (an editable install), a library
that fails the record is rebuilt at first use by `_kernel_build` from the `.cc` beside it (one
compilation, several seconds, once however many processes start at the same time); otherwise,
and whenever loading fails, the machine's default solver (`default_staircase`,
`default_kernel("auto")`) falls back to the jnp/LAPACK path
(`LapackStaircase`) with one warning per process, and asking for the kernels
(`default_kernel(True)`, the flag `staircase_kernel=True` of the solvers) raises.
"""

import contextlib
import ctypes
import functools
import json
import os
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from . import _kernel_build

_LIBRARY = Path(__file__).with_name("_staircase_kernel.so")
_TARGETS = {"factor": "StaircaseFactor", "solve": "StaircaseSolve", "collocation": "StaircaseFactorCollocation"}
_SUFFIX = {jnp.dtype(jnp.float64): "F64", jnp.dtype(jnp.float32): "F32"}


class KernelWarning(RuntimeWarning):
    """The compiled staircase kernels were asked for by `"auto"` and cannot be used."""


@functools.cache
def _problem() -> str | None:
    """Load the compiled library and register its targets with XLA, once: None when done, else
    why not (a phrase)."""
    try:
        return _load(_LIBRARY)
    except Exception as e:  # noqa: BLE001 - whatever a broken install raises, "auto" must fall back
        return f"loading {_LIBRARY.name} raised {type(e).__name__}: {e}"


def _load(library: Path) -> str | None:
    if not library.exists():
        return (f"{library.name} is not installed: the install found no C++ compiler, or compiling failed; "
                "reinstall landing_jax with a C++ compiler on PATH")
    stale = _untrusted(library)
    if stale is not None:
        build = _builder(library)
        if build is None:
            return f"{stale}; reinstall landing_jax to rebuild it"
        with _lock(library):
            stale = _untrusted(library)  # another process may have rebuilt it while this one waited
            if stale is not None:
                failure = build(library.parent, in_place=True)
                if failure is not None:
                    return f"{stale}, and rebuilding it failed: {failure}"
                stale = _untrusted(library)
                if stale is not None:  # the source changed during the build
                    return f"{stale}, even after a rebuild"
    return _register(library)


_sha256 = _kernel_build.sha256


def _untrusted(library: Path) -> str | None:
    """Why `library`'s build record does not vouch for it, or None if it does."""
    import jaxlib

    record = library.with_suffix(".json")
    try:
        info = json.loads(record.read_text())
    except FileNotFoundError:
        return f"{library.name} has no build record {record.name} (built by an older landing_jax, or by hand)"
    except (OSError, ValueError) as e:
        return f"{library.name}'s build record {record.name} is unreadable ({e})"
    if not isinstance(info, dict):
        return f"{library.name}'s build record {record.name} is not a JSON object"
    if info.get("library_sha256") != _sha256(library):
        return f"{library.name} is not the library its build record describes (replaced after the build)"
    source = library.with_suffix(".cc")
    if source.exists() and info.get("source_sha256") != _sha256(source):
        return f"{library.name} is stale: {source.name} changed after it was compiled"
    if info.get("jaxlib") != jaxlib.__version__:
        return (f"{library.name} was compiled against jaxlib {info.get('jaxlib')} and this process runs jaxlib "
                f"{jaxlib.__version__}, whose XLA FFI may differ (pip install --no-build-isolation compiles "
                "against the installed jaxlib)")
    return None


def _builder(library: Path):
    """`_kernel_build.build` where `library` may be rebuilt where it is: its build record says it
    was built in place (an editable install, or an earlier rebuild), its source is beside it and
    its folder is writable; else None (an installed wheel, whose library only a reinstall
    replaces, or no readable record). Nothing outside the library's folder is read."""
    try:
        info = json.loads(library.with_suffix(".json").read_text())
    except (OSError, ValueError):
        return None
    in_place = isinstance(info, dict) and info.get("in_place") is True
    if not (in_place and library.with_suffix(".cc").is_file() and os.access(library.parent, os.W_OK)):
        return None
    return _kernel_build.build


@contextlib.contextmanager
def _lock(library: Path):
    """Hold a lock beside `library`, so that processes starting at once (pytest's workers)
    rebuild it once, one after another finding it fresh."""
    try:
        import fcntl
    except ImportError:  # not POSIX: concurrent rebuilds each replace the files whole
        yield
        return
    with open(library.with_suffix(".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        yield


def _register(library: Path) -> str | None:
    try:
        handle = ctypes.cdll.LoadLibrary(str(library))
    except OSError as e:
        return f"{library.name} does not load ({e})"
    functions = {}
    for base in _TARGETS.values():  # every symbol first: a missing one registers none
        for suffix in _SUFFIX.values():
            try:
                functions[base + suffix] = getattr(handle, base + suffix)
            except AttributeError:
                return f"{library.name} has no symbol {base + suffix} (built from another version of the kernels)"
    for name, function in functions.items():
        try:
            jax.ffi.register_ffi_target(f"landing_jax_{name}", jax.ffi.pycapsule(function), platform="cpu")
        except Exception as e:  # noqa: BLE001 - XLA's error types vary between versions
            return f"registering {name} with XLA failed ({type(e).__name__}: {e})"
    return None


@functools.cache
def _warn_fallback(problem: str) -> None:
    warnings.warn(f"landing_jax cannot use its compiled staircase kernels: {problem}. The solvers use the "
                  "jnp/LAPACK path (the same answers, slower on CPU); pass staircase_kernel=False to choose "
                  "it without this warning.", KernelWarning, stacklevel=4)


def available() -> bool:
    """Return whether the compiled kernels are installed and load."""
    return _problem() is None


def default_kernel(kernel: bool | str) -> bool:
    """Resolve `"auto"`: the kernels on a CPU backend when they are installed and load, else
    not (with one warning per process, saying why)."""
    if kernel == "auto":
        if jax.default_backend() != "cpu":
            return False
        problem = _problem()
        if problem is not None:
            _warn_fallback(problem)
        return problem is None
    if not isinstance(kernel, bool):
        raise ValueError(f"staircase_kernel must be True, False or 'auto', not {kernel!r}")
    if kernel:
        _require()
    return kernel


def _require() -> None:
    problem = _problem()
    if problem is not None:
        raise RuntimeError(f"staircase_kernel=True, but the compiled staircase kernels cannot be used: {problem}. "
                           "Pass staircase_kernel=False (or 'auto') for the jnp/LAPACK path.")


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
