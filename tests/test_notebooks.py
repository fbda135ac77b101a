"""Every notebook executes, on small sizes (TECTUM_NB_SMALL=1), without a cell error; and is stored
without outputs."""
from pathlib import Path

import jax
import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))
CELL_TIMEOUT = 300  # s; the slowest small cell (a first compile on a busy 2-core machine) takes ~30 s


def test_the_notebooks_are_there():
    assert [p.name for p in NOTEBOOKS] == ["00_quickstart.ipynb", "01_paper_figures.ipynb",
                                           "02_serial_vs_parallel.ipynb", "03_grasp_trials.ipynb",
                                           "04_three_d.ipynb", "05_sensor.ipynb"]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_stored_without_outputs(path):
    book = nbformat.read(path, as_version=4)
    for cell in book.cells:
        if cell.cell_type == "code":
            assert cell.outputs == [] and cell.execution_count is None, f"{path.name} has outputs"


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_executes(path, tmp_path, monkeypatch):
    monkeypatch.setenv("TECTUM_NB_SMALL", "1")
    # the kernel reads the suite's persistent compilation cache (conftest): the reflex programs the
    # tests compiled for the same shapes are not compiled again
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", jax.config.jax_compilation_cache_dir)
    monkeypatch.setenv("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")
    book = nbformat.read(path, as_version=4)
    # run in a scratch folder: notebooks that write files (03's GIF) leave nothing in the checkout
    client = NotebookClient(book, timeout=CELL_TIMEOUT, kernel_name="python3",
                            resources={"metadata": {"path": str(tmp_path)}})
    client.execute()  # raises CellExecutionError, naming the cell, on any error
