"""The compiled kernels' build and load. Without a compiler, or with one that fails, the build
hook installs the package without them. At load, a library that its build record does not
vouch for (a stale source, a replaced library, another jaxlib, no record), one that does not
load, lacks a symbol or that XLA refuses is not used: `staircase_kernel="auto"` falls back to
the jnp/LAPACK path with one warning, and `staircase_kernel=True` raises. In a source tree a
stale library is rebuilt first, once however many processes ask at the same time.

Each test builds a project tree of its own in tmp_path (the real `.cc`, `hatch_build.py` and
`pyproject.toml`) and points `landing_jax.bvp._kernel` at it; the compilers are small Python
scripts (they copy a shared library that is not the kernels, or fail), so only the one slow test
runs the real compiler."""

import importlib.util
import json
import shutil
import sys
import threading
import time
import types
import warnings
from pathlib import Path

import jax
import jaxlib
import pytest

from landing_jax.bvp import _kernel

ROOT = Path(__file__).resolve().parents[1]
BVP = Path("landing_jax/bvp")
#: A shared library that loads but exports none of the kernels' symbols.
OTHER_LIBRARY = getattr(importlib.import_module("_ctypes"), "__file__", None)
needs_other_library = pytest.mark.skipif(OTHER_LIBRARY is None, reason="_ctypes is built into this Python")


def _sha256(path: Path) -> str:
    return _kernel._sha256(path)


@pytest.fixture
def tree(tmp_path) -> Path:
    """A source tree of landing_jax with the kernels' source and build scripts, no library."""
    root = tmp_path / "project"
    (root / BVP).mkdir(parents=True)
    for name in ("_staircase_kernel.cc", "_kernel_build.py"):
        shutil.copy(ROOT / BVP / name, root / BVP)
    for name in ("hatch_build.py", "pyproject.toml"):
        shutil.copy(ROOT / name, root)
    return root


@pytest.fixture
def hatch_build(monkeypatch):
    """hatch_build.py, loaded as hatchling loads it. Hatchling is in pip's isolated build
    environment only, so where it is not importable a stand-in for its `BuildHookInterface`
    (the same constructor) takes its place."""
    try:
        import hatchling.builders.hooks.plugin.interface  # noqa: F401
    except ModuleNotFoundError:
        class BuildHookInterface:
            def __init__(self, root, config, build_config, metadata, directory, target_name, app=None):
                self.root, self.config, self.directory, self.target_name = root, config, directory, target_name

        names = ["hatchling", "hatchling.builders", "hatchling.builders.hooks", "hatchling.builders.hooks.plugin",
                 "hatchling.builders.hooks.plugin.interface"]
        for name in names:
            monkeypatch.setitem(sys.modules, name, types.ModuleType(name))
        sys.modules[names[-1]].BuildHookInterface = BuildHookInterface
    spec = importlib.util.spec_from_file_location("hatch_build_under_test", ROOT / "hatch_build.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _hook(hatch_build, root: Path):
    return hatch_build.StaircaseKernelHook(str(root), {}, None, None, str(root / "dist"), "wheel")


def _build_data() -> dict:
    return {"pure_python": True, "infer_tag": False, "force_include": {}}


@pytest.fixture
def no_compiler(monkeypatch, tmp_path):
    """CXX unset and a PATH without c++ or g++ (nor anything else)."""
    monkeypatch.delenv("CXX", raising=False)
    (tmp_path / "empty").mkdir()
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    assert shutil.which("c++") is None and shutil.which("g++") is None


def _compiler(path: Path, body: str) -> str:
    """An executable Python script standing in for c++ (it gets c++'s arguments)."""
    path.write_text(f"#!{sys.executable}\nimport shutil, sys, time\nargs = sys.argv[1:]\n{body}\n")
    path.chmod(0o755)
    return str(path)


def _copying_compiler(tmp_path, library, seconds=0.0) -> str:
    """A compiler that writes `library` where -o says, after `seconds`, and logs each run."""
    return _compiler(tmp_path / "copying-c++", f"time.sleep({seconds})\n"
                     f"open({str(tmp_path / 'runs')!r}, 'a').write('run\\n')\n"
                     f"shutil.copy({str(library)!r}, args[args.index('-o') + 1])")


def _failing_compiler(tmp_path) -> str:
    return _compiler(tmp_path / "failing-c++",
                     "sys.stderr.write('_staircase_kernel.cc:1:1: error: expected unqualified-id\\n')\nsys.exit(1)")


@pytest.fixture
def load_from(monkeypatch):
    """Point `_kernel` at another library (a fresh process: nothing loaded, nothing warned),
    on a CPU backend."""
    monkeypatch.setattr(jax, "default_backend", lambda: "cpu")

    def point(library: Path):
        monkeypatch.setattr(_kernel, "_LIBRARY", library)
        _kernel._problem.cache_clear()
        _kernel._warn_fallback.cache_clear()

    yield point
    _kernel._problem.cache_clear()  # the real library's state, again at its next use
    _kernel._warn_fallback.cache_clear()


def _record(library: Path, **changes) -> None:
    """The build record that vouches for `library` and the `.cc` beside it, built in place (an
    editable install), with `changes`."""
    info = {"source_sha256": _sha256(library.with_suffix(".cc")), "library_sha256": _sha256(library),
            "jaxlib": jaxlib.__version__, "compiler": "c++", "in_place": True}
    library.with_suffix(".json").write_text(json.dumps(info | changes))


def _falls_back_with_one_warning(match: str) -> str:
    """Three "auto" resolutions: the LAPACK path each time, one warning saying `match`; and
    `staircase_kernel=True` raises, saying it too. Returns the warning."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert [_kernel.default_kernel("auto") for _ in range(3)] == [False, False, False]
        assert not _kernel.available()
    caught = [w for w in caught if issubclass(w.category, _kernel.KernelWarning)]
    assert len(caught) == 1, [str(w.message) for w in caught]
    message = str(caught[0].message)
    assert match in message and "jnp/LAPACK path" in message, message
    with pytest.raises(RuntimeError, match="staircase_kernel=True") as raised:
        _kernel.default_kernel(True)
    assert match in str(raised.value)
    return message


# ---- the build hook -------------------------------------------------------------------------


@pytest.mark.parametrize("version", ["standard", "editable"])
def test_without_a_compiler_the_hook_installs_the_package_without_the_kernels(tree, hatch_build, no_compiler,
                                                                              version, capsys):
    build_data = _build_data()
    _hook(hatch_build, tree).initialize(version, build_data)
    assert build_data == _build_data()  # a pure-Python wheel, no library in it
    assert not (tree / BVP / "_staircase_kernel.so").exists() and not (tree / BVP / "_staircase_kernel.json").exists()
    err = capsys.readouterr().err
    assert "no C++ compiler found" in err and "installing without the staircase kernels" in err


def test_a_compiler_that_fails_or_does_not_run_leaves_the_install_going(tree, hatch_build, monkeypatch, tmp_path,
                                                                        capsys):
    for compiler, says in [(_failing_compiler(tmp_path), "error: expected unqualified-id"),
                           (str(tmp_path / "no-such-c++"), "No such file")]:
        monkeypatch.setenv("CXX", compiler)
        build_data = _build_data()
        _hook(hatch_build, tree).initialize("standard", build_data)
        assert build_data == _build_data()
        err = capsys.readouterr().err
        assert says in err and "installing without the staircase kernels" in err, err
        assert sorted(p.name for p in (tree / BVP).iterdir()) == ["_kernel_build.py",
                                                                  "_staircase_kernel.cc"]  # no leftovers


@needs_other_library
def test_the_hook_ships_the_library_with_its_record(tree, hatch_build, monkeypatch, tmp_path):
    """The record holds the SHA-256 of the source and of the library, and the build's jaxlib;
    a wheel carries both files, an editable install leaves them in the tree."""
    monkeypatch.setenv("CXX", _copying_compiler(tmp_path, OTHER_LIBRARY))
    library = tree / BVP / "_staircase_kernel.so"
    build_data = _build_data()
    _hook(hatch_build, tree).initialize("standard", build_data)
    info = json.loads(library.with_suffix(".json").read_text())
    assert info["source_sha256"] == _sha256(library.with_suffix(".cc"))
    assert info["library_sha256"] == _sha256(library) == _sha256(Path(OTHER_LIBRARY))
    assert info["jaxlib"] == jaxlib.__version__ and info["in_place"] is False  # a wheel's library is not rebuilt
    assert build_data["pure_python"] is False and build_data["infer_tag"] is True
    assert build_data["force_include"] == {str(library): str(BVP / library.name),
                                           str(library.with_suffix(".json")): str(BVP / "_staircase_kernel.json")}
    build_data = _build_data()
    _hook(hatch_build, tree).initialize("editable", build_data)
    assert build_data == _build_data() and library.exists()
    assert json.loads(library.with_suffix(".json").read_text())["in_place"] is True
    assert sorted(p.name for p in (tree / BVP).iterdir()) == [
        "_kernel_build.py", "_staircase_kernel.cc", "_staircase_kernel.json", "_staircase_kernel.so"]


# ---- loading: every failure falls back with one warning ---------------------------------------------


def test_a_library_not_installed_falls_back_with_one_warning(tree, load_from):
    load_from(tree / BVP / "_staircase_kernel.so")
    _falls_back_with_one_warning("_staircase_kernel.so is not installed")


def test_on_another_backend_auto_does_not_look_for_the_kernels(tree, load_from, monkeypatch):
    load_from(tree / BVP / "_staircase_kernel.so")
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert _kernel.default_kernel("auto") is False


def _record_stale_source(library, **changes):
    _record(library, source_sha256="0" * 64, **changes)


def _record_other_library(library, **changes):
    _record(library, library_sha256="0" * 64, **changes)


def _record_other_jaxlib(library, **changes):
    _record(library, jaxlib="0.4.30", **changes)


def _no_record(library, **changes):
    pass


def _corrupt_record(library, **changes):
    library.with_suffix(".json").write_text('{"source_sha256": ')


UNTRUSTED = {
    "stale source": (_record_stale_source, "is stale: _staircase_kernel.cc changed after it was compiled"),
    "replaced library": (_record_other_library, "is not the library its build record describes"),
    "another jaxlib": (_record_other_jaxlib, f"compiled against jaxlib 0.4.30 and this process runs jaxlib "
                                            f"{jaxlib.__version__}"),
    "no record": (_no_record, "has no build record _staircase_kernel.json"),
    "corrupt record": (_corrupt_record, "build record _staircase_kernel.json is unreadable"),
}


@needs_other_library
@pytest.mark.parametrize("case", UNTRUSTED)
def test_a_library_its_record_does_not_vouch_for_is_not_loaded_outside_a_source_tree(tree, load_from, monkeypatch,
                                                                                     case):
    """As in an installed wheel (a record of a library not built in place, or none): it is not
    rebuilt, even with its source and a compiler beside it."""
    library = tree / BVP / "_staircase_kernel.so"
    shutil.copy(OTHER_LIBRARY, library)
    write, says = UNTRUSTED[case]
    write(library, in_place=False)
    runs = library.parent / "runs"
    monkeypatch.setenv("CXX", _compiler(library.parent / "logging-c++", f"open({str(runs)!r}, 'a').write('run')"))
    loaded = []
    monkeypatch.setattr(_kernel, "_register", loaded.append)
    load_from(library)
    message = _falls_back_with_one_warning(says)
    assert "reinstall landing_jax" in message and loaded == [] and not runs.exists()


@needs_other_library
def test_a_library_without_the_kernels_symbols_falls_back_with_one_warning(tree, load_from):
    library = tree / BVP / "_staircase_kernel.so"
    shutil.copy(OTHER_LIBRARY, library)
    _record(library)
    load_from(library)
    _falls_back_with_one_warning("has no symbol StaircaseFactorF64")


def test_a_library_that_does_not_load_falls_back_with_one_warning(tree, load_from):
    library = tree / BVP / "_staircase_kernel.so"
    library.write_bytes(b"not a shared library")
    _record(library)
    load_from(library)
    _falls_back_with_one_warning("_staircase_kernel.so does not load")


@pytest.mark.skipif(not _kernel.available(), reason="the compiled kernels are not installed")
def test_a_registration_error_falls_back_with_one_warning(tree, load_from, monkeypatch):
    library = tree / BVP / "_staircase_kernel.so"
    shutil.copy(_kernel._LIBRARY, library)
    _record(library)

    def refuse(name, capsule, platform):
        raise RuntimeError(f"{name} is refused")

    monkeypatch.setattr(jax.ffi, "register_ffi_target", refuse)
    load_from(library)
    _falls_back_with_one_warning("registering StaircaseFactorF64 with XLA failed (RuntimeError")


# ---- in a source tree a stale library is rebuilt ----------------------------------------------------


@needs_other_library
def test_in_a_source_tree_a_stale_library_is_rebuilt_then_loaded(tree, load_from, monkeypatch, tmp_path):
    """The rebuild (here a library without the kernels' symbols) gets a fresh record; then the
    load goes on, and its failure is the one warned about."""
    library = tree / BVP / "_staircase_kernel.so"
    shutil.copy(OTHER_LIBRARY, library)
    _record_stale_source(library)
    monkeypatch.setenv("CXX", _copying_compiler(tmp_path, OTHER_LIBRARY))
    load_from(library)
    _falls_back_with_one_warning("has no symbol StaircaseFactorF64")
    assert (tmp_path / "runs").read_text() == "run\n"
    assert _kernel._untrusted(library) is None


@needs_other_library
def test_a_failed_rebuild_falls_back_with_one_warning_saying_why(tree, load_from, monkeypatch, tmp_path):
    library = tree / BVP / "_staircase_kernel.so"
    shutil.copy(OTHER_LIBRARY, library)
    _record_other_jaxlib(library)
    monkeypatch.setenv("CXX", _failing_compiler(tmp_path))
    load_from(library)
    message = _falls_back_with_one_warning("rebuilding it failed")
    assert "compiled against jaxlib 0.4.30" in message and "error: expected unqualified-id" in message


@needs_other_library
def test_processes_finding_a_stale_library_at_once_rebuild_it_once(tree, monkeypatch, tmp_path):
    """Two loads at once (threads here; processes lock the same file): the second waits for the
    first's rebuild and finds the library fresh."""
    library = tree / BVP / "_staircase_kernel.so"
    shutil.copy(OTHER_LIBRARY, library)
    _record_stale_source(library)
    monkeypatch.setenv("CXX", _copying_compiler(tmp_path, OTHER_LIBRARY, seconds=0.5))
    monkeypatch.setattr(_kernel, "_register", lambda library: None)
    results = []
    threads = [threading.Thread(target=lambda: results.append(_kernel._load(library))) for _ in range(2)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert results == [None, None]
    assert (tmp_path / "runs").read_text() == "run\n"


@pytest.mark.slow
def test_the_real_build_and_the_rebuild_of_a_stale_library(tree, hatch_build, load_from, monkeypatch):
    """With the real compiler: the build's record vouches for its library, an edit of the `.cc`
    makes it stale, and the first use rebuilds and loads it (the time is printed: `pytest -m slow -s -k real_build`)."""
    if shutil.which("c++") is None and shutil.which("g++") is None:
        pytest.skip("no C++ compiler")
    library = tree / BVP / "_staircase_kernel.so"
    start = time.perf_counter()
    assert hatch_build.build(tree) is None
    built = time.perf_counter() - start
    assert _kernel._untrusted(library) is None
    # Not loaded before the edit: a process that has loaded a library gets that one back from
    # dlopen for the same path, rebuilt or not (and `_kernel` loads once per process).
    source = library.with_suffix(".cc")
    source.write_text(source.read_text() + "\n// an edit\n")
    assert "is stale" in _kernel._untrusted(library)
    registered = []
    monkeypatch.setattr(jax.ffi, "register_ffi_target", lambda name, capsule, platform: registered.append(name))
    load_from(library)
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert _kernel.default_kernel("auto") is True
    rebuilt = time.perf_counter() - start
    assert _kernel._untrusted(library) is None and len(registered) == 6
    print(f"build {built:.1f} s, stale rebuild and load {rebuilt:.1f} s")
