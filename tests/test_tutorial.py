"""docs/tutorial.ipynb runs top to bottom in a fresh kernel (nbclient), as a new user
would run it; the committed notebook carries no outputs."""

from __future__ import annotations

import time

import pytest
from conftest import ROOT

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

NOTEBOOK = ROOT / "docs" / "tutorial.ipynb"


def test_committed_without_outputs():
    nb = nbformat.read(NOTEBOOK, as_version=4)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code, "the tutorial has no code"
    assert all(not c.outputs and c.execution_count is None for c in code)


def test_tutorial_runs(tmp_path, monkeypatch, capsys):
    nb = nbformat.read(NOTEBOOK, as_version=4)
    monkeypatch.setenv("GCODE_DEM_TUTORIAL_OUT", str(tmp_path))
    monkeypatch.delenv("MPLBACKEND", raising=False)  # (the kernel's inline figures)
    client = nbclient.NotebookClient(
        nb,
        timeout=300,
        kernel_name="python3",
        resources={"metadata": {"path": str(NOTEBOOK.parent)}},
    )
    start = time.perf_counter()
    client.execute()  # raises CellExecutionError naming the cell that failed
    wall = time.perf_counter() - start
    with capsys.disabled():
        print(f"\n  tutorial: {len(nb.cells)} cells in {wall:.1f} s")
    # it did what it says: results, the ParaView files and the page are there
    for name in ("dataset1.nc", "box.nc", "box.xdmf", "box.h5", "box_healing.glb", "box.html"):
        assert (tmp_path / name).is_file(), name
    outputs = "".join(
        o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.outputs
    )
    assert "energy balance error" in outputs and "page: 1656 of 1656 elements" in outputs
    figures = [
        o for c in nb.cells for o in c.get("outputs", []) if "image/png" in o.get("data", {})
    ]
    assert len(figures) == 3
