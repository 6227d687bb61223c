"""The notebooks run headless from a clean kernel, without errors."""

from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat", reason="notebook tests need the [test] extra (nbformat, nbclient)")
nbclient = pytest.importorskip("nbclient")

NOTEBOOKS = sorted((Path(__file__).resolve().parent.parent / "notebooks").glob("*.ipynb"))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_executes(path, tmp_path, monkeypatch):
    monkeypatch.setenv("MPLBACKEND", "Agg")
    if path.name == "08_mujoco.ipynb":
        pytest.importorskip("mujoco", reason="notebook 08 needs the [mujoco] extra")
    nb = nbformat.read(path, as_version=4)
    # executed in a scratch folder: a notebook writes only where it is told
    client = nbclient.NotebookClient(nb, timeout=120, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}})
    client.execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.output_type == "error"]
    assert not errors, errors
    images = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if "image/png" in o.get("data", {})]
    assert images, f"{path.name} shows no figure"


def test_the_notebooks_are_there():
    assert [p.name for p in NOTEBOOKS] == ["01_model.ipynb", "02_tracking.ipynb", "03_mpc_vs_pi.ipynb", "04_codegen.ipynb",
                                           "05_identification.ipynb", "06_planning.ipynb", "07_sensing.ipynb",
                                           "08_mujoco.ipynb"]
