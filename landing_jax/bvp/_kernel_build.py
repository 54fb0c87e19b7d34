"""Compile the staircase CPU kernels (`_staircase_kernel.cc`, in this folder) into
`_staircase_kernel.so` beside it, with its build record `_staircase_kernel.json`.

Run by `pip install` (the build hook `hatch_build.py` loads this file by its path, so it needs
the standard library only) and by `landing_jax.bvp._kernel` to rebuild a stale library where
the record says the library was built in place (an editable install). Everything it reads and
writes is in the kernel's own folder.

The record holds the SHA-256 of the source it compiled and of the library it made, the version
of the jaxlib whose XLA FFI headers it compiled against, and `in_place`: whether the library
lives where it was built (an editable install, or a rebuild), so that `_kernel` may rebuild it.
"""

import hashlib
import json
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

SOURCE = "_staircase_kernel.cc"
LIBRARY = "_staircase_kernel.so"
RECORD = "_staircase_kernel.json"


def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def build(folder: Path, in_place: bool) -> str | None:
    """Compile `folder/SOURCE` into `folder/LIBRARY` and write `folder/RECORD`.

    **Arguments:**

    - `folder`: the kernel's folder (`landing_jax/bvp` of a source tree or an unpacked sdist).
    - `in_place`: whether the library is used where it is built (recorded; see the module).

    **Returns:**

    None when the library and its record are written, else why the kernels were left out (a
    phrase). Nothing is raised: the kernels are optional.
    """
    folder = Path(folder)
    source, target, record = folder / SOURCE, folder / LIBRARY, folder / RECORD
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
        with tempfile.TemporaryDirectory(dir=folder, prefix=".build-") as tmp:
            library = Path(tmp) / LIBRARY
            # -O3 without -march=native: the wheel may run on another CPU of the same architecture.
            command = [compiler, "-O3", "-std=c++17", "-shared", "-fPIC", "-w",
                       f"-I{Path(jaxlib.__file__).parent / 'include'}", str(source), "-o", str(library)]
            subprocess.run(command, check=True, capture_output=True, text=True)
            info = {"source_sha256": source_sha256, "library_sha256": sha256(library),
                    "jaxlib": jaxlib.__version__, "compiler": compiler, "in_place": bool(in_place)}
            (Path(tmp) / RECORD).write_text(json.dumps(info, indent=1) + "\n")
            os.replace(library, target)
            os.replace(Path(tmp) / RECORD, record)
    except subprocess.CalledProcessError as e:
        return f"compiling {SOURCE} with {compiler} failed:\n{e.stderr or e.stdout}"
    except OSError as e:  # a compiler that does not run, a read-only tree, no source
        return f"compiling {SOURCE} with {compiler} failed: {e}"
    return None
