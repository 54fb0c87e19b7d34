"""What `import landing_jax` does in a new process: it changes no JAX setting, and it loads
only what solving needs (every new process that solves pays for its import: issue 27's first
landing on a machine that has solved)."""

import subprocess
import sys

SCRIPT = """
import sys, jax
before = {name: getattr(jax.config, name) for name in ("jax_enable_x64", "jax_compilation_cache_dir",
                                                      "jax_persistent_cache_min_compile_time_secs")}
import landing_jax
after = {name: getattr(jax.config, name) for name in before}
assert after == before, (before, after)
loaded = [name for name in ("diffrax", "optax", "optimistix") if name in sys.modules]
assert not loaded, loaded
"""


def test_importing_the_package_changes_no_jax_setting_and_loads_no_training_or_verification_library():
    # diffrax (verification, closed loops), optax (training) and optimistix (a model without
    # the closed-form control) are imported where they are used.
    subprocess.run([sys.executable, "-c", SCRIPT], check=True, timeout=300)
