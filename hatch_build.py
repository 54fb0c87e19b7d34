"""Compile the staircase CPU kernels (`landing_jax/bvp/_staircase_kernel.cc`) during `pip install`.

The kernels are optional: without a C++ compiler, or if the compilation fails, the package
installs without them (with a message) and the solvers use their jnp/LAPACK path. The
compilation itself, and the build record written beside the library, are
`landing_jax/bvp/_kernel_build.py`'s, which `landing_jax.bvp._kernel` also calls to rebuild a
stale library of an editable install; this file needs hatchling only when hatchling runs it.
"""

import importlib.util
import sys
from pathlib import Path

try:
    from hatchling.builders.hooks.plugin.interface import BuildHookInterface
except ModuleNotFoundError:  # loaded without hatchling (the tests): `build` alone is used
    BuildHookInterface = None

BVP = Path("landing_jax/bvp")
TARGET = BVP / "_staircase_kernel.so"
RECORD = TARGET.with_suffix(".json")


def _kernel_build(root: Path):
    """`landing_jax/bvp/_kernel_build.py` of the project at `root`, loaded by its path (the
    package's dependencies are not installed in pip's build environment)."""
    spec = importlib.util.spec_from_file_location("_landing_jax_kernel_build", Path(root) / BVP / "_kernel_build.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def build(root: Path, in_place: bool = True) -> str | None:
    """Compile the kernels of the project at `root` (`_kernel_build.build` of its
    `landing_jax/bvp`): None when done, else why they were left out."""
    return _kernel_build(root).build(Path(root) / BVP, in_place)


if BuildHookInterface is not None:

    class StaircaseKernelHook(BuildHookInterface):
        PLUGIN_NAME = "custom"

        def initialize(self, version, build_data):
            if self.target_name != "wheel":
                return
            editable = version == "editable"  # an editable install loads them from the source tree
            problem = build(Path(self.root), in_place=editable)
            if problem is not None:
                print(f"landing_jax: {problem}; installing without the staircase kernels", file=sys.stderr)
                return
            if not editable:
                build_data["pure_python"] = False
                build_data["infer_tag"] = True
                for path in (TARGET, RECORD):
                    build_data["force_include"][str(Path(self.root) / path)] = str(path)
