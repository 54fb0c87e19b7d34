"""Every notebook in notebooks/ runs top to bottom without an error (LANDING_JAX_NOTEBOOK_QUICK=1:
small batches, and the settings the other tests compile, whose programs the notebook kernels
load from the session's persistent compilation cache; conftest.py runs these tests last)."""

import os
from pathlib import Path

import pytest

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs_without_error(path, tmp_path, jax_cache_dir):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    notebook = nbformat.read(path, as_version=4)
    os.environ["LANDING_JAX_NOTEBOOK_QUICK"] = "1"
    os.environ["JAX_COMPILATION_CACHE_DIR"] = str(jax_cache_dir)
    os.environ["MPLBACKEND"] = "Agg"
    # The kernel inherits this environment; it runs in tmp_path, so files it writes stay there.
    client = nbclient.NotebookClient(notebook, timeout=1200, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute()
    errors = [out for cell in notebook.cells if cell.cell_type == "code"
              for out in cell.get("outputs", []) if out.get("output_type") == "error"]
    assert not errors


def test_there_are_notebooks():
    assert len(NOTEBOOKS) >= 2
