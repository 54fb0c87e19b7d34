"""Compile the staircase CPU kernels (`landing_jax/bvp/_staircase_kernel.cc`) during `pip install`.

The kernels are optional: without a C++ compiler, or if the compilation fails, the package
installs without them (with a warning) and the solvers use their jnp/LAPACK path.
"""

import os
import shutil
import subprocess
import sys
from pathlib import Path

from hatchling.builders.hooks.plugin.interface import BuildHookInterface

SOURCE = Path("landing_jax/bvp/_staircase_kernel.cc")
TARGET = Path("landing_jax/bvp/_staircase_kernel.so")


def _include_dir() -> str:
    import jaxlib

    return str(Path(jaxlib.__file__).parent / "include")


class StaircaseKernelHook(BuildHookInterface):
    PLUGIN_NAME = "custom"

    def initialize(self, version, build_data):
        if self.target_name != "wheel":
            return
        root = Path(self.root)
        source, target = root / SOURCE, root / TARGET
        compiler = os.environ.get("CXX") or shutil.which("c++") or shutil.which("g++")
        if compiler is None:
            print("landing_jax: no C++ compiler found; installing without the staircase kernels",
                  file=sys.stderr)
            return
        # -O3 without -march=native: the wheel may run on another CPU of the same architecture.
        command = [compiler, "-O3", "-std=c++17", "-shared", "-fPIC", "-w", f"-I{_include_dir()}",
                   str(source), "-o", str(target)]
        try:
            subprocess.run(command, check=True, capture_output=True, text=True)
        except (OSError, subprocess.CalledProcessError) as e:
            detail = getattr(e, "stderr", "") or str(e)
            print(f"landing_jax: compiling the staircase kernels failed; installing without them:\n{detail}",
                  file=sys.stderr)
            return
        if version != "editable":  # an editable install loads it from the source tree
            build_data["pure_python"] = False
            build_data["infer_tag"] = True
            build_data["force_include"][str(target)] = str(TARGET)
