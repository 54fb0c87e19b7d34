"""Test configuration: float64 everywhere, and the shared reference solutions as a fixture."""

from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
import pytest  # noqa: E402

#: Independent SciPy solutions of the quadrotor landing problem (see the README beside it).
REFERENCE_PATH = (
    Path(__file__).resolve().parents[2] / "shared" / "reference" / "scipy_pmp_reference.npz"
)


@pytest.fixture(scope="session")
def reference() -> dict[str, np.ndarray]:
    """The reference solutions as a dict of arrays; skips the test when the file is absent."""
    if not REFERENCE_PATH.exists():
        pytest.skip(f"reference solutions not found at {REFERENCE_PATH}")
    with np.load(REFERENCE_PATH) as data:
        return {key: data[key] for key in data.files}


@pytest.fixture
def rng() -> np.random.Generator:
    """A seeded generator, fresh for every test (tests do not depend on their order)."""
    return np.random.default_rng(20240611)
