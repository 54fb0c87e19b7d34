"""Compiled programs, made once per machine: ahead-of-time compilation with a disk cache.

Why: each of the pipeline's stages takes tens of seconds to compile on a CPU, and a notebook
user, a learning loop or a fresh CLI process would otherwise pay it again and again. A
`Program` is one stage for one fixed number of rows (the cascade feeds every batch through
it in sub-batches of that size, so there is one compiled size per stage, whatever the
batch). It is compiled ahead of time (`jax.jit(...).lower(...).compile()`), and its
executable is serialized (`jax.experimental.serialize_executable`) into the user's cache
folder, so that a later process loads it in a fraction of a second instead of compiling.
No JAX setting is changed: the user's own programs see the configuration they made.

The cache key says everything the executable depends on, without tracing the stage (tracing
alone takes seconds): the jax and jaxlib versions, the backend, its devices and the host's
CPU features (XLA compiles for them), a hash of landing_jax's source files and of its
compiled kernel, the stage's name and the static part of its arguments (their treedef and
every non-array value, with memory addresses removed), and the shapes and dtypes of its array
arguments. Python floats in the arguments (tolerances, step-size constants) are arguments of
the compiled program, so changing one does not recompile.

A stale or corrupt entry (another jaxlib, a truncated file, an executable the backend
rejects: jax#38445 reports versions that reject every CPU entry) is ignored, with one
warning, and compiled again. `LANDING_JAX_CACHE_DIR` moves the cache (default
`$XDG_CACHE_HOME/landing_jax`, else `~/.cache/landing_jax`); `LANDING_JAX_CACHE_DIR=""`
turns it off. The folder keeps at most `LANDING_JAX_CACHE_MB` (default 1024) MB: each store
deletes the least recently used entries beyond it (`prune`).
"""

import atexit
import contextlib
import functools
import gc
import hashlib
import math
import os
import pickle
import queue
import re
import sys
import threading
import time
import types
import warnings
from collections.abc import Callable
from pathlib import Path

import equinox as eqx
import jax
import numpy as np

_FORMAT = 1
_PACKAGE = Path(__file__).resolve().parent.parent


class CacheWarning(UserWarning):
    """A compiled program could not be read from or written to the disk cache."""


def cache_dir(environ=os.environ) -> Path | None:
    """Return the folder of landing_jax's compiled programs, or None where turned off
    (`LANDING_JAX_CACHE_DIR=""`)."""
    path = environ.get("LANDING_JAX_CACHE_DIR")
    if path is None:
        path = Path(environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "landing_jax"
    return Path(path) if str(path) else None


#: The most compiled programs the cache folder keeps, in MB, unless `LANDING_JAX_CACHE_MB` says.
DEFAULT_CACHE_MB = 1024


def cache_limit(environ=os.environ) -> int:
    """Return the most bytes of compiled programs the cache folder keeps (`LANDING_JAX_CACHE_MB`,
    default 1024 MB): every edit of landing_jax or upgrade of jax writes a new set of about 35 MB,
    which would otherwise pile up for good."""
    text = environ.get("LANDING_JAX_CACHE_MB", "")
    try:
        return int(float(text) * 2**20) if text else DEFAULT_CACHE_MB * 2**20
    except ValueError:
        _warn_once(f"landing_jax: LANDING_JAX_CACHE_MB={text!r} is not a number; using {DEFAULT_CACHE_MB}")
        return DEFAULT_CACHE_MB * 2**20


def prune(folder: Path, limit: int, keep: Path | None = None) -> list[Path]:
    """Delete the least recently used entries (by modification time: a load touches its entry)
    of `folder` until the rest hold at most `limit` bytes, never `keep`, and the temporary files
    of writers gone an hour since (a writer cut off leaves one); return the deleted paths. Another
    process reading an entry deleted meanwhile keeps its open file, or finds none and compiles."""
    now, entries, deleted = time.time(), [], []
    for path in folder.glob("*"):
        try:
            stat = path.stat()
        except OSError:
            continue
        if path.suffix == ".tmp":
            if now - stat.st_mtime > 3600:
                deleted.append(path)
        elif path.suffix == ".bin" and path != keep:
            entries.append((stat.st_mtime, stat.st_size, path))
    total = sum(size for _, size, _ in entries) + (keep.stat().st_size if keep is not None and keep.exists() else 0)
    for _, size, path in sorted(entries):
        if total <= limit:
            break
        deleted.append(path)
        total -= size
    for path in deleted:
        with contextlib.suppress(OSError):
            path.unlink()
    return deleted


def is_dynamic(leaf) -> bool:
    """The leaves that are arguments of a compiled program: arrays (or their shapes, for a
    program built before any array exists) and Python floats."""
    return eqx.is_array(leaf) or isinstance(leaf, (float, jax.ShapeDtypeStruct, np.ndarray, np.generic))


def _aval(leaf) -> jax.ShapeDtypeStruct:
    if hasattr(leaf, "shape") and hasattr(leaf, "dtype"):  # arrays, tracers, ShapeDtypeStructs
        return jax.ShapeDtypeStruct(tuple(leaf.shape), jax.dtypes.canonicalize_dtype(leaf.dtype))
    return jax.ShapeDtypeStruct((), jax.dtypes.canonicalize_dtype(np.result_type(leaf)))


@functools.cache
def _source_hash() -> str:
    """A hash of landing_jax's Python sources and compiled kernel: any edit changes the key."""
    digest = hashlib.sha256()
    for path in sorted(_PACKAGE.rglob("*")):
        if path.suffix in (".py", ".so", ".cc") and "__pycache__" not in path.parts:
            digest.update(str(path.relative_to(_PACKAGE)).encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()


@functools.cache
def _cpu_features() -> str:
    """The host CPU's model and feature flags (XLA's CPU code is compiled for them)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        import platform

        return platform.processor() + platform.machine()
    lines = [line for line in text.splitlines() if line.startswith(("model name", "flags", "Features"))]
    return "\n".join(sorted(set(lines)))


def _machine() -> str:
    devices = jax.devices()
    return "|".join([jax.__version__, jax.lib.__version__ if hasattr(jax, "lib") else "",
                     jax.default_backend(), str(len(devices)), devices[0].device_kind,
                     str(jax.config.jax_enable_x64), _cpu_features()])


def _describe_leaf(leaf) -> str:
    """A static leaf's description: a Python function by its module, name and code (two
    lambdas differ, and a function pickled by value to another process, as a cluster's task
    is, keeps it); anything else by its repr."""
    fn = getattr(leaf, "__wrapped__", leaf)
    if isinstance(fn, types.FunctionType):
        return f"<function {fn.__module__}.{fn.__qualname__} {_code_digest(fn.__code__)}>"
    return repr(leaf)


def _code_digest(code: types.CodeType) -> str:
    # Nested code objects (a lambda's) by their own digest: their repr holds a file path.
    digest = hashlib.sha256(code.co_code + repr(code.co_names).encode())
    for const in code.co_consts:
        digest.update((_code_digest(const) if isinstance(const, types.CodeType) else repr(const)).encode())
    return digest.hexdigest()[:16]


def _describe_static(static) -> str:
    """A description of the non-array part of the arguments that is stable across processes."""
    leaves = "[" + ", ".join(map(_describe_leaf, jax.tree.leaves(static))) + "]"
    text = repr(jax.tree.structure(static, is_leaf=lambda x: x is None)) + leaves
    return re.sub(r" at 0x[0-9a-fA-F]+", "", text)


@functools.cache
def _register_handlers() -> None:
    """Register the custom-call handlers an executable may call before one is loaded: JAX
    registers LAPACK's only when it first lowers a linear-algebra operation, and landing_jax
    its kernels when first asked for them; an executable loaded before then crashes or fails."""
    import jax.numpy as jnp

    from ..bvp import _kernel

    _kernel.available()
    jax.jit(jnp.linalg.solve).lower(np.eye(2), np.ones(2))


class _XlaGuard:
    """What jaxlib (0.10) cannot do at once in one process, kept apart (a condition variable).

    Deserializing an executable while another runs crashes it, and a serialization is kept
    apart from runs and loads in the same way, as a cheap precaution. (Serializations were also
    kept apart from compiles, for the suite's segfaults, whose cause turned out to be the
    memory-map limit, `release_unused`, docs/history.md 20.6. That put a store off until no
    compile ran, and an executable that ran meanwhile could no longer be serialized: `_store`.)
    So:
    - runs go on at once, and beside compiles (a background compile beside a call's runs is
      the design);
    - a load or a store holds the guard alone among runs, loads and stores, but goes on beside
      a compile (a call must not wait a minute for a program it loads in a fraction of a
      second, nor a compile for another to store its program).
    A waiting load or store goes before new runs and compiles, so that busy threads cannot
    starve it."""

    def __init__(self):
        self._cond = threading.Condition()
        self._running = 0
        self._compiling = 0
        self._exclusive = False
        self._waiting = 0

    @contextlib.contextmanager
    def _shared(self, counter: str):
        with self._cond:
            while self._exclusive or self._waiting:
                self._cond.wait()
            setattr(self, counter, getattr(self, counter) + 1)
        try:
            yield
        finally:
            with self._cond:
                setattr(self, counter, getattr(self, counter) - 1)
                self._cond.notify_all()

    def running(self):
        return self._shared("_running")

    def compiling(self):
        return self._shared("_compiling")

    @contextlib.contextmanager
    def _alone(self):
        with self._cond:
            self._waiting += 1
            while self._exclusive or self._running:
                self._cond.wait()
            self._waiting -= 1
            self._exclusive = True
        try:
            yield
        finally:
            with self._cond:
                self._exclusive = False
                self._cond.notify_all()

    def loading(self):
        return self._alone()

    def storing(self):
        return self._alone()


_GUARD = _XlaGuard()


class Program:
    """One stage, `fn(*args)`, compiled ahead of time for the shapes of `args`.

    **Arguments:**
    - `name`: the stage's name (part of the cache key and of messages).
    - `fn`: a function of pytrees whose result is a pytree of arrays.
    - `args`: example arguments (pytrees of arrays, floats and static values): the program is
      compiled for their array shapes and dtypes and their static values.
    - `result`: rebuilds the result from its flat tuple of arrays (default: the tuple), e.g. an
      `eqx.Module` class whose fields are all arrays, in field order: the structure of a
      result cannot be pickled with the executable (equinox treedefs do not unpickle), and
      tracing the stage again for it would cost seconds.
    - `cache`: the cache folder (default `cache_dir()`; None: no disk cache).
    - `quick`: on a machine whose disk cache lacks it, `compile_in_background` first compiles
      it without optimisation (`compile_quick`), and calls run that until this executable is
      ready.

    Calling it with arguments of the same structure runs the compiled executable; `compile()`
    makes (or loads) it, once, and is safe to call from several threads at once.
    """

    def __init__(self, name: str, fn: Callable, args: tuple, result: Callable = tuple,
                 cache: Path | None | str = "default", quick: bool = False):
        self.name = name
        self.quick = quick
        self._fn = fn
        self._result = result
        dynamic, static = eqx.partition(args, is_dynamic)
        self._static = static
        self._leaves, self._treedef = jax.tree.flatten(dynamic)
        self._avals = [_aval(a) for a in self._leaves]
        self._cache = cache_dir() if cache == "default" else (None if cache is None else Path(cache))
        self._lock = threading.Lock()
        self._compiled = None
        self.source = None  # "compiled" or "cache" once compiled
        self.seconds = 0.0  # spent compiling or loading it
        self._used = 0.0  # when it last ran (`release_unused` drops the least recently used)
        self._computations = 0  # the executable's HLO computations (`_map_count`'s estimate)
        self._quick = None  # the unoptimised executable, run until `_compiled` is ready
        self._quick_planned = False  # `compile_quick` is queued: calls wait for it, not for `compile`
        self._quick_done = threading.Event()
        self._quick_lock = threading.Lock()
        self.quick_seconds = 0.0  # spent compiling the unoptimised executable

    @functools.cached_property
    def key(self) -> str:
        text = "\n".join([str(_FORMAT), _machine(), _source_hash(), self.name, _describe_static(self._static),
                          repr(self._treedef), repr(self._avals)])
        return hashlib.sha256(text.encode()).hexdigest()[:32]

    def _flat(self, *leaves):
        dynamic = jax.tree.unflatten(self._treedef, leaves)
        out = self._fn(*eqx.combine(dynamic, self._static))
        return tuple(jax.tree.leaves(out))

    def _inputs(self, args) -> list:
        dynamic, _ = eqx.partition(args, is_dynamic)
        leaves, treedef = jax.tree.flatten(dynamic)
        if treedef != self._treedef:
            raise ValueError(f"program {self.name}: arguments of another structure than it was compiled for")
        return [np.asarray(a, aval.dtype) if not isinstance(a, jax.Array) else a
                for a, aval in zip(leaves, self._avals)]

    def _path(self) -> Path | None:
        return None if self._cache is None else self._cache / "programs" / f"{self.name}-{self.key}.bin"

    def cached(self) -> bool:
        """Whether the disk cache holds an entry for this program (not checked until loaded)."""
        path = self._path()
        return path is not None and path.exists()

    def load(self) -> bool:
        """Load the executable from the disk cache, if it holds a valid entry; return whether
        the program is ready. Safe from any thread: deserializing waits until no program runs
        (`_GUARD`: one running meanwhile crashes jaxlib 0.10); it takes a fraction of a second."""
        loaded = False
        with self._lock:
            if self._compiled is None:
                path = self._path()
                t0 = time.perf_counter()
                compiled = self._load(path) if path is not None and path.exists() else None
                loaded = compiled is not None
                if compiled is not None:
                    self._compiled, self.source, self._quick = compiled, "cache", None
                    self._quick_done.set()
                    self._computations = _computations(compiled)
                    self.seconds = time.perf_counter() - t0
                    self._used = time.monotonic()
                    with contextlib.suppress(OSError):  # used now: the last one `prune` deletes
                        os.utime(path)
            ready = self._compiled is not None
        if loaded:
            release_unused(keep=self)
        return ready

    def compile(self) -> "Program":
        """Make the executable: from the disk cache where a valid entry exists, else by
        compiling (and then storing it). Returns self."""
        if self.load():
            return self
        with self._lock:
            if self._compiled is None:
                t0 = time.perf_counter()
                with _GUARD.compiling(), _without_jax_cache():
                    compiled = jax.jit(self._flat).lower(*self._avals).compile()
                path = self._path()
                if path is not None:  # before it first runs: one that has run a sort does not serialize
                    _store(path, compiled)
                self._compiled, self.source, self._quick = compiled, "compiled", None
                self._quick_done.set()
                self._computations = _computations(compiled)
                self.seconds = time.perf_counter() - t0
                self._used = time.monotonic()
        release_unused(keep=self)
        return self

    def compile_quick(self) -> None:
        """Make the unoptimised executable (`QUICK_OPTIONS`) that calls run until this program's
        own is ready, unless that one is ready already. It is not stored on disk: a machine
        compiles it once, on its first landing, and loads the optimised one ever after."""
        try:
            with self._quick_lock:
                if self._compiled is None and self._quick is None:
                    t0 = time.perf_counter()
                    with _GUARD.compiling(), _without_jax_cache():
                        quick = jax.jit(self._flat).lower(*self._avals).compile(QUICK_OPTIONS)
                    if self._compiled is None:
                        self._quick = quick
                    self.quick_seconds = time.perf_counter() - t0
        finally:  # a failed compile leaves the calls to `compile` (and to its error)
            self._quick_done.set()

    def _load(self, path: Path):
        from jax.experimental import serialize_executable

        _register_handlers()
        try:
            with open(path, "rb") as fh:
                version, payload, in_tree, out_tree = pickle.load(fh)
            if version != _FORMAT:
                raise ValueError(f"format {version}")
            with _GUARD.loading():
                return serialize_executable.deserialize_and_load(payload, in_tree, out_tree)
        except FileNotFoundError:  # another process's `prune` deleted it meanwhile: not an error
            return None
        except Exception as error:  # noqa: BLE001 - any bad entry is recompiled
            _warn_once(f"landing_jax: ignoring the cached program {path.name} ({type(error).__name__}: "
                       f"{error}); compiling it again")
            return None

    def _ready(self, quick: bool = False):
        """The executable, made if need be (it may have been released since: `release_unused`);
        with `quick`, the unoptimised one while it is queued or there and this one is not ready."""
        if quick and self._quick_planned and self._compiled is None:
            self._quick_done.wait()
            unoptimised = self._quick
            if self._compiled is None and unoptimised is not None:
                return unoptimised
        while True:
            self.compile()
            compiled = self._compiled
            if compiled is not None:
                self._used = time.monotonic()
                return compiled

    def __call__(self, *args, quick: bool = True):
        """Run the program on `args`; with `quick`, its unoptimised executable where that alone
        is planned or ready (`compile_quick`), else wait for its own."""
        compiled = self._ready(quick)
        inputs = self._inputs(args)
        try:
            out = self._run(compiled, inputs)
        except jax.errors.JaxRuntimeError as error:
            # An entry that loads but lacks a function (one serialized from an executable that
            # was itself deserialized) fails only when run: compile it again, once.
            if self.source != "cache" or "not found" not in str(error):
                raise
            _warn_once(f"landing_jax: the cached program {self._path().name} does not run ({error}); "
                       "compiling it again")
            with self._lock:
                self._compiled = None
                self._path().unlink(missing_ok=True)
            out = self._run(self._ready(quick), inputs)
        return self._result(tuple(out))

    def _run(self, compiled, inputs):
        # Finished inside the guard: JAX dispatches asynchronously, and a load must not start
        # while this executable still runs.
        with _GUARD.running():
            return jax.block_until_ready(compiled(*inputs))


@contextlib.contextmanager
def _without_jax_cache():
    """JAX's own persistent cache kept out of this thread's compile, the user's setting left
    as it is for everything else. An executable that JAX loads from its cache serializes
    into an entry that loads but lacks functions when run (jaxlib 0.10: "Function ... not
    found", seen in the suite); and JAX writing its entry serializes the executable beside
    whatever the other threads do (a segfault seen in the suite, beside a load).

    `enable_compilation_cache(False)` alone does not do it: JAX decides once per process, at
    its first compile, whether its cache is used, and the setting then only changes the key,
    so the entry was still written (and a later compile in the same context read it). So: no
    entry is written (the minimum compile time to store one is infinite), and the key
    includes the metadata, which no entry written before this change was stored under."""
    from jax._src import config

    with (config.enable_compilation_cache(False), config.persistent_cache_min_compile_time_secs(math.inf),
          config.compilation_cache_include_metadata_in_key(True)):
        yield


def _computations(compiled) -> int:
    try:
        return sum(len(m.computations()) for m in compiled.runtime_executable().hlo_modules())
    except Exception:  # noqa: BLE001 - an estimate only: a backend without it counts nothing
        return 0


#: Memory maps per HLO computation of a live executable, and those of a process before any,
#: for `_map_count`'s estimate where /proc cannot be read: dropping each of the fast path's six
#: programs in turn freed 16,165 maps for 10,465 computations (1.4 to 2.8 per program, the
#: largest 1.4-1.5; experiments/studies/maps_per_computation.py). 2, to err towards releasing
#: early, and not so far that one program set alone (about 23,000 estimated) is released.
_MAPS_PER_COMPUTATION = 2
_MAPS_BASE = 2000
_MAPS_PATHS = ("/proc/self/maps", "/proc/{pid}/maps")


def _map_count() -> int | None:
    """This process's memory maps: counted in /proc (/proc/self can be missing where
    /proc/<pid> is not), else estimated from the live programs' HLO computations (a system
    without /proc); None where neither can be had."""
    for path in _MAPS_PATHS:
        try:
            with open(path.format(pid=os.getpid()), "rb") as fh:
                count = sum(1 for _ in fh)
        except OSError:
            continue
        if count:
            return count
    with _REGISTRY_LOCK:
        computations = sum(p._computations for p in _PROGRAMS.values() if p._compiled is not None)
    return _MAPS_BASE + _MAPS_PER_COMPUTATION * computations if computations else None


@functools.cache
def _map_limit() -> int | None:
    """The kernel's limit on a process's memory maps: Linux's default (65,530) where it cannot
    be read there; None elsewhere (no such limit)."""
    try:
        return int(Path("/proc/sys/vm/max_map_count").read_text())
    except (OSError, ValueError):
        return 65530 if sys.platform.startswith("linux") else None


#: The share of the kernel's limit on a process's memory maps (Linux `vm.max_map_count`, 65530
#: by default) above which `release_unused` drops executables.
MAP_SHARE = 0.5


def release_unused(keep: "Program | None" = None) -> int:
    """Drop the executables of the least recently run programs (never `keep`, nor one that is
    being compiled or loaded) while this process's memory maps exceed `MAP_SHARE` of the
    kernel's limit; return how many were dropped. A dropped program is loaded again from the
    disk cache (a fraction of a second) or compiled when next called.

    Why: XLA's CPU code maps about five pages, in three maps, for every compiled kernel, and a
    set of the fast path's programs holds some 3000 kernels: 17,000 maps compiled, 9,700 loaded
    (experiments/studies/memory_maps.py).
    A process past the limit (65,530) cannot map memory, and jaxlib then crashes wherever it
    next does (a compile, a load, a serialization): four such configurations in one notebook,
    or the suite's long-lived workers (37,000 maps mid-suite; six segfaults, docs/history.md
    20.6). With the limit lowered to 6,000, loading one set crashed in the same way."""
    limit = _map_limit()
    count = _map_count() if limit else None
    if count is None or count <= MAP_SHARE * limit:
        return 0
    with _REGISTRY_LOCK:
        order = sorted((p for p in _PROGRAMS.values() if p is not keep and p._compiled is not None),
                       key=lambda p: p._used)
    dropped = 0
    for prog in order:
        if not prog._lock.acquire(blocking=False):  # being compiled or loaded: in use
            continue
        try:
            prog._compiled = None  # a call running it holds its own reference until it ends
            gc.collect()  # its maps go only when the executable is freed
        finally:
            prog._lock.release()
        dropped += 1
        count = _map_count()
        if count is None or count <= 0.8 * MAP_SHARE * limit:
            break
    return dropped


def _store(path: Path, compiled) -> None:
    """Write `compiled` into the disk cache at `path`, before it first runs: XLA's CPU sort
    keeps the comparator it looks up at its first run, and an executable that has run one no
    longer serializes ("UNIMPLEMENTED: `LessThan` is not serializable"; a store put off until
    no compile ran lost refine's and the full pipeline's entries so, docs/history.md 23)."""
    from jax.experimental import serialize_executable

    try:
        with _GUARD.storing():
            payload, in_tree, out_tree = serialize_executable.serialize(compiled)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
        with open(tmp, "wb") as fh:
            pickle.dump((_FORMAT, payload, in_tree, out_tree), fh)
        os.replace(tmp, path)  # atomic: a reader sees the old entry, or the whole new one
        prune(path.parent, cache_limit(), keep=path)
    except Exception as error:  # noqa: BLE001 - a cache that cannot be written only costs time
        _warn_once(f"landing_jax: could not store the compiled program {path.name} "
                   f"({type(error).__name__}: {error})")


def fields_of(cls) -> Callable:
    """The `result` of a `Program` whose stage returns a `cls`: an `eqx.Module` whose fields
    are all arrays, rebuilt from its leaves in field order."""
    return lambda leaves: cls(*leaves)


_WARNED: set = set()


def _warn_once(message: str) -> None:
    if message not in _WARNED:
        _WARNED.add(message)
        warnings.warn(message, CacheWarning, stacklevel=3)


#: Every `Program` of this process, by key: a configuration whose static part and shapes are
#: the same as an earlier one's reuses its executables, whatever its arrays and floats.
_PROGRAMS: dict[str, Program] = {}
_REGISTRY_LOCK = threading.Lock()


def programs_made() -> list[dict]:
    """This process's programs: name, where each came from ("compiled", "cache", or None
    where not made yet), the seconds it took, and those of its unoptimised executable (0.0
    where none was compiled: `Program.quick`) (what the benchmarks report)."""
    with _REGISTRY_LOCK:
        return [{"name": p.name, "source": p.source, "seconds": p.seconds, "quick_seconds": p.quick_seconds}
                for p in _PROGRAMS.values()]


def program(name: str, fn: Callable, args: tuple, result: Callable = tuple, cache: Path | None | str = "default",
            quick: bool = False):
    """Return this process's `Program` for (name, the static part and shapes of args): the
    one made earlier with the same key, or a new one (not compiled yet)."""
    new = Program(name, fn, args, result, cache, quick)
    with _REGISTRY_LOCK:
        return _PROGRAMS.setdefault(new.key, new)


# (program, "now", "quick", "ahead-quick" or "ahead"): "quick" ones by `Program.compile_quick`,
# "ahead" ones at a lower priority.
_QUEUE: "queue.Queue[tuple[Program, str]]" = queue.Queue()
_STARTED: set = set()
_WORKERS: list = []
#: Threads that compile in the background. One: the programs every call needs come first in
#: the queue (front, assess, conclude), and a second compile at the same time slows the first
#: one down (XLA's CPU compiler splits its code generation over the cores): on this 2-core
#: machine with the other core busy, the first landing took 142.0 s with two threads and
#: 54.1 s with one (docs/history.md, 16.1).
COMPILE_THREADS = 1


_BUSY = [0]
_QUEUE_IDLE = threading.Event()
_QUEUE_IDLE.set()


def _lower_priority() -> None:
    """Give this thread (and the threads its compiles start) a lower CPU priority, for good (an
    unprivileged thread cannot raise it again): a call that runs programs then keeps the cores
    it needs while a stage compiles ahead in the background. On Linux the nice value is per
    thread; elsewhere this does nothing."""
    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), BACKGROUND_NICE)
    except (AttributeError, OSError):
        pass


#: The nice value of the background compile threads (see `_lower_priority`).
BACKGROUND_NICE = 10


#: The compile options of a `Program.quick` program's first executable. XLA's compile of front
#: (8 rows) took 11.8 s against 26.8 s, and the executable ran 3.2x slower (optimisation level 0
#: alone: 19.6 s and 2.8x; docs/history.md 23, `experiments/studies/compile_stage.py`).
QUICK_OPTIONS = {"xla_backend_optimization_level": 0, "xla_cpu_use_fusion_emitters": False}


def _compile_forever():
    lowered = False
    while True:
        prog, kind = _QUEUE.get()
        if kind.startswith("ahead") and not lowered:
            _lower_priority()
            lowered = True
        with _REGISTRY_LOCK:
            _BUSY[0] += 1
            _QUEUE_IDLE.clear()
        try:
            if kind.endswith("quick"):
                prog.compile_quick()
            elif prog._compiled is None:
                prog.compile()
        except Exception:  # noqa: BLE001 - the caller that needs it compiles it again and sees the error
            pass
        finally:
            with _REGISTRY_LOCK:
                _BUSY[0] -= 1
                if _BUSY[0] == 0:
                    _QUEUE_IDLE.set()


def _finish_compiles() -> None:
    """At exit: drop the programs not started and wait for those compiling (a compile cut off
    by the interpreter's exit aborts the process; a finished one is kept in the disk cache)."""
    while True:
        try:
            _QUEUE.get_nowait()
        except queue.Empty:
            break
    _QUEUE_IDLE.wait()


def wait_for_background_compiles() -> None:
    """Return once no program is compiling in the background or queued (a benchmark calls it
    before it times anything: a compile running meanwhile takes a core)."""
    while True:
        with _REGISTRY_LOCK:
            if _QUEUE.empty() and _BUSY[0] == 0:
                return
        time.sleep(0.05)


def compile_in_background(programs, ahead=(), quick: bool = True) -> None:
    """Make every one of `programs`, then of `ahead`, ready: `programs` the disk cache holds
    are loaded here, `ahead` (programs a call may need later) that it holds are loaded when a
    call first needs one (a first landing need not wait for them), and the others are
    compiled, in order, in daemon threads, `ahead` at a lower CPU priority, so that the calls
    running meanwhile keep the cores. A later call that needs one waits only for what is left
    of its compilation (`Program.compile` holds a lock), and one that needs none does not wait
    at all.

    With `quick`, a `Program.quick` one is compiled unoptimised in its place
    (`Program.compile_quick`), and calls run that until its own executable is ready. The own
    executables are compiled after every unoptimised one, at the lower priority, in the order
    of `programs` then `ahead`, each at its place among the rest of `ahead`. So every stage can
    soon run, and the order says which becomes fast, or stops making calls wait, first."""
    # Only programs not handed to the queue before are loaded here: `load` takes the program's
    # lock, which a background compile holds, so loading one being compiled would make every
    # later call wait for that compile, needed or not (a single state waited 28 s on `full`).
    with _REGISTRY_LOCK:
        now = [p for p in programs if p.key not in _STARTED and p._compiled is None]
        later = [p for p in ahead if p.key not in _STARTED and p._compiled is None and p not in now]
        _STARTED.update(p.key for p in now + later)
    now = [p for p in now if not p.load()]
    later = [p for p in later if not p.cached()]
    first = [p for p in now + later if p.quick and quick]
    items = [(p, "quick" if p in first else "now") for p in now]
    items += [(p, "ahead-quick") for p in later if p in first]
    items += [(p, "ahead") for p in now + later if p in first or p in later]
    with _REGISTRY_LOCK:
        for prog in first:
            prog._quick_planned = True
        for item in items:
            _QUEUE.put(item)
        if not _WORKERS:
            atexit.register(_finish_compiles)
        while len(_WORKERS) < COMPILE_THREADS:
            thread = threading.Thread(target=_compile_forever, name="landing_jax-compile", daemon=True)
            thread.start()
            _WORKERS.append(thread)
