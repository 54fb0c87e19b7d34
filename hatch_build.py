"""Compile the staircase CPU kernels (`landing_jax/bvp/_staircase_kernel.cc`) during `pip install`.

The kernels are optional: without a C++ compiler, or if the compilation fails, the package
installs without them (with a message) and the solvers use their jnp/LAPACK path.

Beside the library the build writes its record, `_staircase_kernel.json`: the SHA-256 of the
source it compiled and of the library it made, and the version of the jaxlib whose XLA FFI
headers it compiled against. `landing_jax.bvp._kernel` checks the record before it loads the
library, and in a source tree (an editable install) calls `build` below to rebuild a stale one,
so this file needs hatchling only when hatchling runs it.
"""

import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

try:
    from hatchling.builders.hooks.plugin.interface import BuildHookInterface
except ModuleNotFoundError:  # landing_jax rebuilding a stale kernel at run time: `build` alone is used
    BuildHookInterface = None

SOURCE = Path("landing_jax/bvp/_staircase_kernel.cc")
TARGET = Path("landing_jax/bvp/_staircase_kernel.so")
RECORD = TARGET.with_suffix(".json")


def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def build(root: Path) -> str | None:
    """Compile `root/SOURCE` into `root/TARGET` and write `root/RECORD`.

    **Arguments:**

    - `root`: the project's root (the folder of this file, or an unpacked sdist).

    **Returns:**

    None when the library and its record are written, else why the kernels were left out (a
    phrase). Nothing is raised: the kernels are optional.
    """
    root = Path(root)
    source, target, record = root / SOURCE, root / TARGET, root / RECORD
    compiler = os.environ.get("CXX") or shutil.which("c++") or shutil.which("g++")
    if not compiler:
        return "no C++ compiler found (set CXX, or put c++ or g++ on PATH)"
    try:
        import jaxlib  # the XLA FFI headers; the build requires it (pyproject.toml)
    except ImportError as e:
        return f"jaxlib, whose XLA FFI headers the kernels need, is not importable ({e})"
    try:
        # Hashed before compiling: a source edited during the compilation reads as stale afterwards.
        source_sha256 = sha256(source)
        # Written beside the target and moved over it, each file at once: a process that has the
        # old library mapped keeps it, and no process sees a half-written library or record.
        with tempfile.TemporaryDirectory(dir=target.parent, prefix=".build-") as tmp:
            library = Path(tmp) / target.name
            # -O3 without -march=native: the wheel may run on another CPU of the same architecture.
            command = [compiler, "-O3", "-std=c++17", "-shared", "-fPIC", "-w",
                       f"-I{Path(jaxlib.__file__).parent / 'include'}", str(source), "-o", str(library)]
            subprocess.run(command, check=True, capture_output=True, text=True)
            info = {"source_sha256": source_sha256, "library_sha256": sha256(library),
                    "jaxlib": jaxlib.__version__, "compiler": compiler}
            (Path(tmp) / record.name).write_text(json.dumps(info, indent=1) + "\n")
            os.replace(library, target)
            os.replace(Path(tmp) / record.name, record)
    except subprocess.CalledProcessError as e:
        return f"compiling {SOURCE.name} with {compiler} failed:\n{e.stderr or e.stdout}"
    except OSError as e:  # a compiler that does not run, a read-only tree, no source
        return f"compiling {SOURCE.name} with {compiler} failed: {e}"
    return None


if BuildHookInterface is not None:

    class StaircaseKernelHook(BuildHookInterface):
        PLUGIN_NAME = "custom"

        def initialize(self, version, build_data):
            if self.target_name != "wheel":
                return
            problem = build(Path(self.root))
            if problem is not None:
                print(f"landing_jax: {problem}; installing without the staircase kernels", file=sys.stderr)
                return
            if version != "editable":  # an editable install loads them from the source tree
                build_data["pure_python"] = False
                build_data["infer_tag"] = True
                for path in (TARGET, RECORD):
                    build_data["force_include"][str(Path(self.root) / path)] = str(path)
