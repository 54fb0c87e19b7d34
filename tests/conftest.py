"""Test configuration: float64 everywhere, and the reference solutions as a fixture."""

import atexit
import os
import shutil
import sys
import tempfile
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
import pytest  # noqa: E402

# A persistent compilation cache for the session, shared by the pytest-xdist workers and the
# notebook kernels that tests/test_notebooks.py starts: they solve with the settings these
# tests compile, and load the programs instead of compiling them again. The first process to
# import this file (the xdist controller, or the only process without xdist) creates it and
# passes it on through the environment, which the workers and kernels inherit; that process
# also removes it at exit, after the workers have finished.
if not os.environ.get("LANDING_JAX_TEST_CACHE"):
    _created = tempfile.mkdtemp(prefix="landing_jax_cache_")
    os.environ["LANDING_JAX_TEST_CACHE"] = _created
    atexit.register(shutil.rmtree, _created, ignore_errors=True)
_JAX_CACHE = Path(os.environ["LANDING_JAX_TEST_CACHE"])
jax.config.update("jax_compilation_cache_dir", str(_JAX_CACHE))
# Subprocesses (the CLI, the sharded solve, a killed dataset run) use it too, and the CLI's own
# default cache (~/.cache/landing_jax) stays out of the way of the tests.
os.environ["JAX_COMPILATION_CACHE_DIR"] = str(_JAX_CACHE)
# landing_jax's own cache of compiled programs (`landing_jax.pipeline._programs`), in the same
# session folder: every worker, subprocess and notebook kernel loads what another compiled.
os.environ["LANDING_JAX_CACHE_DIR"] = str(_JAX_CACHE / "landing_jax")


@pytest.fixture(scope="session")
def jax_cache_dir() -> Path:
    """The session's persistent JAX compilation cache directory."""
    return _JAX_CACHE


def _group(item) -> str:
    """The pytest-xdist group of a test (`--dist loadgroup`): one worker runs a whole group.

    The notebooks solve with the programs tests/test_pipeline.py and tests/test_warmstart.py
    compile, so they share their
    group and run after it, loading those programs from the compilation cache instead of
    compiling them at the same time on the other worker. The sharded tests compile their own
    programs (in a subprocess), and so does the concurrent sub-batches test (sub-batches of two
    rows), so they go to the other worker, late enough that the pipeline
    fixture it compares with is in the cache by then; every other module is a group of its
    own (its module-scoped fixtures are then computed once)."""
    if item.path.name in ("test_pipeline.py", "test_warmstart.py") and (
            "sharded" in item.name or "concurrent" in item.name):
        return "sharded"
    if item.path.name in ("test_pipeline.py", "test_warmstart.py", "test_notebooks.py"):
        return "pipeline"
    return item.path.name


#: Groups that start first (the longest; "sharded" after two others, see `_group`); the rest
#: follow in file order.
_FIRST_GROUPS = {"pipeline": 0, "test_gradients.py": 1, "test_solver.py": 2, "sharded": 3}


def pytest_configure(config):
    # One line in the log on what `release_unused` sees here: the memory maps it counts, against
    # the kernel's limit (a run on another machine can then say whether the count is read).
    if os.environ.get("PYTEST_XDIST_WORKER") is None:
        from landing_jax.pipeline import _programs

        print(f"landing_jax suite: memory maps {_programs._map_count()} of a limit of {_programs._map_limit()}",
              file=sys.stderr)


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config, items):
    """Group the tests for pytest-xdist and order them: the longest groups first, and in the
    pipeline group the notebooks last (when the cache holds the pipeline's programs)."""
    for item in items:
        item.add_marker(pytest.mark.xdist_group(_group(item)))
    items.sort(key=lambda item: (_FIRST_GROUPS.get(_group(item), len(_FIRST_GROUPS)),
                                 item.path.name == "test_notebooks.py"))


#: Optimal landings solved by the SciPy baseline (`landing_jax.baselines.scipy_quadrotor`, no
#: JAX), made by `python experiments/make_test_data.py`; its docstring describes the layout.
REFERENCE_PATH = Path(__file__).resolve().parent / "data" / "reference_solutions.npz"


@pytest.fixture(scope="session")
def reference() -> dict[str, np.ndarray]:
    """The reference solutions as a dict of arrays. The file is part of the repository: a
    missing file is an error, not a reason to skip the tests that check against it."""
    if not REFERENCE_PATH.exists():
        pytest.fail(
            f"reference solutions not found at {REFERENCE_PATH}; generate them with "
            "`python experiments/make_test_data.py`",
            pytrace=False,
        )
    with np.load(REFERENCE_PATH) as data:
        return {key: data[key] for key in data.files}


@pytest.fixture
def rng() -> np.random.Generator:
    """A seeded generator, fresh for every test (tests do not depend on their order)."""
    return np.random.default_rng(20240611)
