"""Compiled programs made once per machine: a program compiled in one process is loaded, not
compiled, by the next, also where the user runs JAX's own persistent cache; a corrupt or stale
cache entry is compiled again with one warning; the cache folder follows LANDING_JAX_CACHE_DIR,
and "" turns it off; it keeps its most recently used entries within LANDING_JAX_CACHE_MB;
floats are arguments, not part of a program's identity; a compile leaves the user's JAX cache
as it was. (Small stand-in programs: the pipeline's own take minutes to compile.)"""

import os
import subprocess
import sys
import textwrap
import threading
import time
import warnings
from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

from landing_jax.pipeline import CacheWarning, cache_dir
from landing_jax.pipeline._programs import (
    Program,
    cache_limit,
    compile_in_background,
    program,
    prune,
    wait_for_background_compiles,
)


class Scale(eqx.Module):
    factor: float
    power: int = eqx.field(static=True, default=2)


def _fn(m: Scale, x):
    return (m.factor * x**m.power,)


def _program(tmp_path, factor=3.0, power=2, name="scale"):
    return Program(name, _fn, (Scale(factor, power), np.zeros(5)), cache=tmp_path)


def test_the_cache_folder_follows_the_environment():
    assert cache_dir({"LANDING_JAX_CACHE_DIR": "/some/where"}) == Path("/some/where")
    assert cache_dir({"LANDING_JAX_CACHE_DIR": ""}) is None
    assert cache_dir({"XDG_CACHE_HOME": "/xdg"}) == Path("/xdg/landing_jax")
    assert cache_dir({}) == Path.home() / ".cache" / "landing_jax"


def test_a_program_is_compiled_once_then_loaded_from_the_cache(tmp_path):
    first = _program(tmp_path)
    (out,) = first(Scale(3.0), np.arange(5.0))
    np.testing.assert_array_equal(out, 3.0 * np.arange(5.0) ** 2)
    assert first.source == "compiled"
    assert len(list((tmp_path / "programs").glob("scale-*.bin"))) == 1
    again = _program(tmp_path)
    (out,) = again(Scale(3.0), np.arange(5.0))
    assert again.source == "cache"
    np.testing.assert_array_equal(out, 3.0 * np.arange(5.0) ** 2)


def test_floats_are_arguments_and_static_fields_are_identity(tmp_path):
    base = _program(tmp_path)
    assert _program(tmp_path, factor=5.0).key == base.key  # another float: the same program
    (out,) = base(Scale(5.0), np.ones(5))
    np.testing.assert_array_equal(out, 5.0 * np.ones(5))
    assert _program(tmp_path, power=3).key != base.key  # another static value: another program
    assert Program("scale", _fn, (Scale(3.0), np.zeros(6)), cache=tmp_path).key != base.key  # another shape
    # One Program per key in a process, whatever the float.
    assert program("scale", _fn, (Scale(1.0), np.zeros(5)), cache=tmp_path) is program(
        "scale", _fn, (Scale(2.0), np.zeros(5)), cache=tmp_path)


def test_arguments_of_another_structure_are_refused(tmp_path):
    prog = _program(tmp_path)
    with pytest.raises(ValueError, match="another structure"):
        prog(Scale(3.0, power=3), np.zeros(5))


@pytest.mark.parametrize("damage", ["truncated", "garbage", "empty"])
def test_a_corrupt_cache_entry_is_compiled_again_with_one_warning(tmp_path, damage):
    _program(tmp_path, name=f"bad_{damage}").compile()
    (entry,) = (tmp_path / "programs").glob(f"bad_{damage}-*.bin")
    data = entry.read_bytes()
    entry.write_bytes({"truncated": data[: len(data) // 2], "garbage": b"not a program" * 10, "empty": b""}[damage])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        prog = _program(tmp_path, name=f"bad_{damage}")
        (out,) = prog(Scale(2.0), np.ones(5))
    assert prog.source == "compiled"
    np.testing.assert_array_equal(out, 2.0 * np.ones(5))
    mine = [w for w in caught if issubclass(w.category, CacheWarning)]
    assert len(mine) == 1 and "ignoring the cached program" in str(mine[0].message)
    # The entry was written again, whole: the next process loads it.
    assert _program(tmp_path, name=f"bad_{damage}").load()


def test_an_unwritable_cache_only_warns(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("a file where the cache folder would be")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        (out,) = Program("unwritable", _fn, (Scale(3.0), np.zeros(5)), cache=blocker)(Scale(3.0), np.ones(5))
    np.testing.assert_array_equal(out, 3.0 * np.ones(5))
    assert any(issubclass(w.category, CacheWarning) and "could not store" in str(w.message) for w in caught)


def _entry(folder, name, size, age):
    path = folder / name
    path.write_bytes(b"x" * size)
    past = time.time() - age
    os.utime(path, (past, past))
    return path


def test_the_cache_keeps_its_most_recently_used_entries_within_its_limit(tmp_path):
    old, older, newest = (_entry(tmp_path, f"{name}.bin", 400, age)
                          for name, age in (("old", 20), ("older", 30), ("new", 10)))
    stale_tmp = _entry(tmp_path, "gone.bin.1.2.tmp", 10, 7200)
    live_tmp = _entry(tmp_path, "writing.bin.3.4.tmp", 10, 5)
    kept = _entry(tmp_path, "just_stored.bin", 400, 40)  # the oldest time, but the one just written
    deleted = prune(tmp_path, limit=1000, keep=kept)
    assert sorted(p.name for p in deleted) == sorted([older.name, old.name, stale_tmp.name])
    assert newest.exists() and kept.exists() and live_tmp.exists()
    assert prune(tmp_path, limit=1000, keep=kept) == []


def test_the_cache_limit_follows_the_environment():
    assert cache_limit({"LANDING_JAX_CACHE_MB": "2"}) == 2 * 2**20
    assert cache_limit({}) == cache_limit({"LANDING_JAX_CACHE_MB": ""}) > 100 * 2**20
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert cache_limit({"LANDING_JAX_CACHE_MB": "lots"}) == cache_limit({})
    assert any(issubclass(w.category, CacheWarning) for w in caught)


def test_a_store_prunes_and_a_load_marks_its_entry_used(tmp_path, monkeypatch):
    folder = tmp_path / "programs"
    folder.mkdir()
    stranger = _entry(folder, "other_version.bin", 10**6, 100)
    monkeypatch.setenv("LANDING_JAX_CACHE_MB", "0.5")
    prog = _program(tmp_path, name="pruning").compile()
    assert not stranger.exists() and prog._path().exists()
    past = time.time() - 1000
    os.utime(prog._path(), (past, past))
    assert _program(tmp_path, name="pruning").load()
    assert prog._path().stat().st_mtime > past + 500


_FRESH = textwrap.dedent("""
    import sys
    import jax
    jax.config.update("jax_enable_x64", True)
    import numpy as np
    sys.path.insert(0, sys.argv[1])
    from pathlib import Path
    from test_programs import Scale, _program
    prog = _program(Path(sys.argv[2]))
    print(prog.source if prog.load() else "not cached", float(prog(Scale(3.0), np.arange(5.0))[0].sum()))
""")


def test_a_fresh_process_loads_what_another_compiled(tmp_path):
    tests = str(Path(__file__).resolve().parent)
    env = dict(os.environ)
    outputs = []
    for _ in range(2):
        run = subprocess.run([sys.executable, "-c", _FRESH, tests, str(tmp_path)], env=env, capture_output=True,
                             text=True, timeout=300)
        assert run.returncode == 0, run.stderr[-2000:]
        outputs.append(run.stdout.split())
    assert outputs[0][0] == "not" and outputs[1][0] == "cache"
    assert outputs[0][-1] == outputs[1][-1]


def test_a_program_without_a_cache_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    prog = Program("nocache", _fn, (Scale(3.0), np.zeros(5)), cache=None)
    (out,) = prog(Scale(3.0), jnp.ones(5))
    np.testing.assert_array_equal(out, 3.0 * np.ones(5))
    assert list(tmp_path.iterdir()) == []


_WITH_JAX_CACHE = textwrap.dedent("""
    import contextlib, sys, warnings
    import jax
    jax.config.update("jax_enable_x64", True)
    if sys.argv[2]:  # the user's own persistent cache, every program kept
        jax.config.update("jax_compilation_cache_dir", sys.argv[2])
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
    import numpy as np
    import jax.numpy as jnp
    from pathlib import Path
    from landing_jax.pipeline import _programs
    if sys.argv[3] == "unsafe":  # as before the fix: JAX's cache serves the library's compile
        _programs._without_jax_cache = contextlib.nullcontext

    def fn(a, x):  # a few fusions, a loop and a LAPACK call
        y = jnp.where(x > a, jnp.sin(x), jnp.cos(x)[::-1])
        z = jax.lax.fori_loop(0, 5, lambda i, v: v + jnp.max(jnp.abs(v), axis=-1, keepdims=True) * 0.1, y)
        return (jnp.sum(z > 0.2, axis=0), jnp.linalg.solve(jnp.eye(3) + z[:3, :3] ** 2, z[:3, 0]))

    prog = _programs.Program("fusions", fn, (0.5, np.zeros((6, 6))), cache=Path(sys.argv[1]))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = prog(0.5, np.arange(36.0).reshape(6, 6) / 36)
    warned = any(issubclass(w.category, _programs.CacheWarning) for w in caught)
    print(prog.source, "warned" if warned else "quiet", float(np.asarray(out[1]).sum()))
""")


def _run_fusions(cache, jax_cache, mode="safe"):
    run = subprocess.run([sys.executable, "-c", _WITH_JAX_CACHE, str(cache), str(jax_cache), mode],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    return run.stdout.split()


@pytest.mark.parametrize("mode", ["safe", "unsafe"])
def test_a_program_compiled_under_the_users_jax_cache_loads_and_runs_in_the_next_process(tmp_path, mode):
    # The second process finds the program in JAX's own cache (the first put it there, as the
    # library did before). An executable JAX loads from there serializes into an entry that
    # lacks functions when run (jaxlib 0.10), so the library compiles with JAX's cache off
    # ("safe"); an entry made otherwise ("unsafe") is caught when it runs, compiled again with
    # one warning, and the answer is unchanged.
    jax_cache, first, second = tmp_path / "jax", tmp_path / "first", tmp_path / "second"
    reference = _run_fusions(first, jax_cache, "unsafe")
    assert reference[:2] == ["compiled", "quiet"]
    assert _run_fusions(second, jax_cache, mode)[:2] == ["compiled", "quiet"]
    again = _run_fusions(second, "")
    if mode == "safe":
        assert again[:2] == ["cache", "quiet"]
    else:
        assert again[:2] == ["compiled", "warned"]
        assert _run_fusions(second, "")[:2] == ["cache", "quiet"]  # the entry was replaced
    assert again[2] == reference[2]


_USERS_JAX_CACHE = textwrap.dedent("""
    import os, sys, threading
    import jax
    jax.config.update("jax_compilation_cache_dir", sys.argv[2])
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
    import numpy as np
    import jax.numpy as jnp
    from pathlib import Path
    from landing_jax.pipeline import _programs
    jnp.sin(jnp.ones(3)).block_until_ready()  # the process's first compile: JAX's cache is in use
    before = set(os.listdir(sys.argv[2]))
    prog = _programs.Program("alone", lambda a, x: (jnp.cos(x) * a,), (0.5, np.zeros(4)), cache=Path(sys.argv[1]))
    thread = threading.Thread(target=prog.compile)  # as the background compiles run it
    thread.start()
    thread.join()
    print(len(before), len(set(os.listdir(sys.argv[2])) - before), prog.source)
""")


def test_a_library_compile_writes_nothing_into_the_users_jax_cache(tmp_path):
    # JAX decides at a process's first compile whether its cache is in use; turning the
    # setting off afterwards only changed the key, and JAX still wrote the library's program
    # (serializing it, which crashed jaxlib beside a load in another thread).
    run = subprocess.run([sys.executable, "-c", _USERS_JAX_CACHE, str(tmp_path / "ours"), str(tmp_path / "jax")],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    before, added, source = run.stdout.split()
    assert int(before) >= 1  # the user's own compile was kept: their cache works
    assert int(added) == 0 and source == "compiled"
    assert list((tmp_path / "ours" / "programs").glob("alone-*.bin"))  # the library's own cache has it


def test_a_call_does_not_wait_on_a_compile_it_does_not_run(tmp_path):
    # Every `solve` hands its programs to the background compiler again; one of them still
    # compiling there must not hold up the call (a single state waited 28 s on `full`).
    entered, release, done = threading.Event(), threading.Event(), threading.Event()

    def slow(m, x):  # traced once, at its compile: holds the compile in progress
        entered.set()
        release.wait(60)
        return (m.factor * x,)

    prog = program(f"slow-{os.getpid()}-{id(tmp_path)}", slow, (Scale(2.0), np.zeros(3)), cache=tmp_path)
    compile_in_background([prog])
    assert entered.wait(60)
    again = threading.Thread(target=lambda: (compile_in_background([prog]), done.set()))
    again.start()
    returned = done.wait(10)
    release.set()
    again.join(60)
    assert returned, "compile_in_background waited for a compile in progress"
    wait_for_background_compiles()
    (out,) = prog(Scale(2.0), np.ones(3))
    np.testing.assert_array_equal(out, 2.0 * np.ones(3))


def test_a_program_needed_later_is_loaded_from_the_cache_when_first_called(tmp_path):
    # A first landing does not wait for loading the stages it may never run.
    _program(tmp_path, name="later")(Scale(3.0), np.zeros(5))  # compiled, stored
    again = _program(tmp_path, name="later")
    compile_in_background([], [again])
    assert again.source is None  # neither loaded nor queued for compiling
    (out,) = again(Scale(2.0), np.arange(5.0))
    assert again.source == "cache"
    np.testing.assert_array_equal(out, 2.0 * np.arange(5.0) ** 2)


def test_a_quick_program_runs_unoptimised_until_its_own_is_ready(tmp_path, monkeypatch):
    # A fresh machine's first landing runs front unoptimised (compiled in less than half the
    # time) while front itself compiles in the background; only front itself is stored.
    name = f"quick-{os.getpid()}-{id(tmp_path)}"
    prog = program(name, _fn, (Scale(3.0), np.zeros(5)), cache=tmp_path, quick=True)
    release = threading.Event()
    own_compile = prog.compile
    monkeypatch.setattr(prog, "compile", lambda: (release.wait(60), own_compile())[1])
    compile_in_background([prog], [prog])
    waited, patient = [], None
    try:
        (out,) = prog(Scale(2.0), np.arange(5.0))
        np.testing.assert_array_equal(out, 2.0 * np.arange(5.0) ** 2)
        assert prog.source is None and prog.quick_seconds > 0.0  # the unoptimised one ran
        assert not list((tmp_path / "programs").glob(f"{name}-*.bin"))
        # A call that will not run it (a long batch: `Stages.quick`) waits for the program's own.
        patient = threading.Thread(target=lambda: waited.append(prog(Scale(2.0), np.ones(5), quick=False)))
        patient.start()
        patient.join(0.5)
        assert not waited  # its own compile is held, so it cannot have returned
    finally:
        release.set()
        if patient is not None:
            patient.join(60)
    np.testing.assert_array_equal(waited[0][0], 2.0 * np.ones(5))
    wait_for_background_compiles()
    assert prog.source == "compiled" and prog._quick is None  # replaced, and let go
    (out,) = prog(Scale(2.0), np.arange(5.0))
    np.testing.assert_array_equal(out, 2.0 * np.arange(5.0) ** 2)
    assert len(list((tmp_path / "programs").glob(f"{name}-*.bin"))) == 1


def test_a_quick_program_the_cache_holds_is_loaded_not_compiled_again(tmp_path):
    name = f"quick-cached-{os.getpid()}-{id(tmp_path)}"
    Program(name, _fn, (Scale(3.0), np.zeros(5)), cache=tmp_path)(Scale(3.0), np.zeros(5))  # stored
    again = Program(name, _fn, (Scale(3.0), np.zeros(5)), cache=tmp_path, quick=True)
    compile_in_background([again], [again])
    assert again.source == "cache" and again.quick_seconds == 0.0
    wait_for_background_compiles()
    assert again.source == "cache"


def test_a_quick_program_whose_quick_compile_fails_is_compiled_by_its_call(tmp_path, monkeypatch):
    from landing_jax.pipeline import _programs

    name = f"quick-fails-{os.getpid()}-{id(tmp_path)}"
    prog = program(name, _fn, (Scale(3.0), np.zeros(5)), cache=tmp_path, quick=True)
    monkeypatch.setattr(_programs, "QUICK_OPTIONS", {"no_such_xla_option": 1})
    compile_in_background([prog])  # not in `ahead`: its own compile goes first there
    (out,) = prog(Scale(2.0), np.ones(5))
    np.testing.assert_array_equal(out, 2.0 * np.ones(5))
    assert prog.source == "compiled"
    wait_for_background_compiles()


def test_a_load_waits_while_a_program_runs():
    from landing_jax.pipeline._programs import _XlaGuard

    guard, loaded, events = _XlaGuard(), threading.Event(), []

    def load():
        with guard.loading():
            events.append("load")
        loaded.set()

    with guard.running():
        thread = threading.Thread(target=load)
        thread.start()
        assert not loaded.wait(0.5)  # the load waits for the run
        events.append("run ends")
    assert loaded.wait(10)
    thread.join(10)
    assert events == ["run ends", "load"]


def test_a_program_is_stored_before_it_first_runs_even_beside_another_compile(tmp_path):
    # XLA's CPU sort keeps the comparator it looks up at its first run, and an executable that
    # has run one no longer serializes; a store put off until no compile ran lost entries so.
    from landing_jax.pipeline._programs import _GUARD

    other_compile, release = threading.Event(), threading.Event()

    def compiling_elsewhere():
        with _GUARD.compiling():
            other_compile.set()
            release.wait(60)

    thread = threading.Thread(target=compiling_elsewhere)
    thread.start()
    try:
        assert other_compile.wait(10)
        prog = Program(f"sorts-{os.getpid()}-{id(tmp_path)}", lambda m, x: (jnp.sort(m.factor * x),),
                       (Scale(3.0), np.zeros(5)), cache=tmp_path)
        (out,) = prog(Scale(-1.0), np.arange(5.0))  # compiled and run while the other compile goes on
        np.testing.assert_array_equal(out, -np.arange(5.0)[::-1])
        assert prog.source == "compiled" and prog.cached()
    finally:
        release.set()
        thread.join(10)
    again = Program(prog.name, lambda m, x: (jnp.sort(m.factor * x),), (Scale(3.0), np.zeros(5)), cache=tmp_path)
    (out,) = again(Scale(2.0), np.arange(5.0))
    assert again.source == "cache"
    np.testing.assert_array_equal(out, 2.0 * np.arange(5.0))


def test_the_guard_keeps_a_store_from_runs_but_not_from_compiles():
    from landing_jax.pipeline._programs import _XlaGuard

    guard = _XlaGuard()
    with guard.compiling(), guard.storing():  # a store beside a compile
        pass
    with guard.running(), guard.compiling():  # a background compile beside a call's runs
        pass
    stored = threading.Event()

    def store():
        with guard.storing():
            stored.set()

    with guard.running():
        thread = threading.Thread(target=store)
        thread.start()
        assert not stored.wait(0.5)  # the store waits for the run
    assert stored.wait(10)
    thread.join(10)


def _twice(x):
    return 2 * x


def test_a_configuration_sent_to_a_worker_keeps_its_programs_identity():
    # A cluster's task is pickled by value: the shipped problem (its t_f network's activation)
    # must describe itself the same there, or every worker compiles its own stages.
    import cloudpickle

    from landing_jax.pipeline import LandingProblem
    from landing_jax.pipeline._programs import _describe_static, is_dynamic

    problem = LandingProblem()
    static = lambda p: _describe_static(eqx.partition(p, is_dynamic)[1])
    assert static(cloudpickle.loads(cloudpickle.dumps(problem))) == static(problem)
    # Functions are told apart by their code, not only their name.
    assert _describe_static([lambda x: x + 1]) != _describe_static([lambda x: x + 2])
    assert _describe_static([cloudpickle.loads(cloudpickle.dumps(_twice))]) == _describe_static([_twice])


def test_near_the_memory_map_limit_the_least_recently_run_programs_are_released(tmp_path, monkeypatch):
    # XLA's CPU code takes about three memory maps per kernel, and a process past the kernel's
    # limit (vm.max_map_count) crashes in jaxlib: old programs are dropped first, and a dropped
    # one is loaded again from the disk cache when next called.
    from landing_jax.pipeline import _programs

    # The process's maps modelled from the start, not read: a long-lived worker of the suite
    # holds more than half the real limit in programs outside this test's registry, so the
    # real count made each compile below release the test's earlier programs (CI failed so).
    # Each program holds 30: under a limit of 1000 nothing is released while they are made;
    # under 100, three are past half of it and one is below 0.4 of it.
    limit = [1000]
    monkeypatch.setattr(_programs, "_map_limit", lambda: limit[0])
    monkeypatch.setattr(_programs, "_map_count",
                        lambda: 30 * sum(p._compiled is not None for p in _programs._PROGRAMS.values()))
    monkeypatch.setattr(_programs, "_PROGRAMS", {})
    progs = [program(f"released{k}", _fn, (Scale(3.0, k + 1), np.zeros(5)), cache=tmp_path) for k in range(3)]
    for k, prog in enumerate(progs):  # compiled, stored and run in this order
        prog(Scale(3.0, k + 1), np.arange(5.0))
    assert all(p._compiled is not None for p in progs)
    limit[0] = 100
    assert _programs.release_unused(keep=progs[2]) == 2
    assert progs[0]._compiled is None and progs[1]._compiled is None and progs[2]._compiled is not None
    (out,) = progs[0](Scale(2.0, 1), np.arange(5.0))
    np.testing.assert_array_equal(out, 2.0 * np.arange(5.0))
    assert progs[0].source == "cache"
    # Loading it released the others but itself (it is the most recently run now).
    assert progs[0]._compiled is not None and progs[2]._compiled is None


def test_where_the_memory_maps_cannot_be_counted_nothing_is_released(tmp_path, monkeypatch):
    from landing_jax.pipeline import _programs

    monkeypatch.setattr(_programs, "_map_limit", lambda: 100)
    monkeypatch.setattr(_programs, "_map_count", lambda: None)
    monkeypatch.setattr(_programs, "_PROGRAMS", {})
    made = [program(f"unreleased{k}", _fn, (Scale(3.0, k + 1), np.zeros(5)), cache=tmp_path) for k in range(2)]
    for k, prog in enumerate(made):
        prog(Scale(3.0, k + 1), np.arange(5.0))
    assert _programs.release_unused() == 0 and all(p._compiled is not None for p in made)


def test_where_proc_cannot_be_read_the_memory_maps_are_estimated_from_the_live_programs(tmp_path, monkeypatch):
    from landing_jax.pipeline import _programs

    monkeypatch.setattr(_programs, "_PROGRAMS", {})
    monkeypatch.setattr(_programs, "_MAPS_PATHS", (str(tmp_path / "no-such-maps"),))
    assert _programs._map_count() is None  # no live program: nothing to estimate from
    prog = program("estimated", _fn, (Scale(3.0, 1), np.zeros(5)), cache=tmp_path)
    prog(Scale(3.0, 1), np.arange(5.0))
    assert prog._computations > 0
    assert _programs._map_count() == _programs._MAPS_BASE + _programs._MAPS_PER_COMPUTATION * prog._computations
