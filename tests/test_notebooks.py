"""The notebooks run headless from a clean kernel, without errors."""

from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat", reason="notebook tests need the [test] extra (nbformat, nbclient)")
nbclient = pytest.importorskip("nbclient")

NOTEBOOKS = sorted((Path(__file__).resolve().parent.parent / "notebooks").glob("*.ipynb"))
#: Shorter closed loops for the test: a cell injected after the notebook's cell tagged "parameters" (as papermill
#: does), so that every cell runs as written, on shorter runs (03: 7 s still covers the settled window from 5 s and
#: the force pulse at 6-6.5 s; 04: its parity, timing and replay cells print and draw the same things from 5 s).
PARAMETERS = {"03_mpc_vs_pi.ipynb": "DURATION = 7.0", "04_codegen.ipynb": "DURATION = 5.0"}


def _inject_parameters(nb, source: str) -> None:
    tagged = [i for i, c in enumerate(nb.cells) if "parameters" in c.get("metadata", {}).get("tags", [])]
    assert len(tagged) == 1, "the notebook has one cell tagged 'parameters'"
    nb.cells.insert(tagged[0] + 1, nbformat.v4.new_code_cell(source))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_executes(path, tmp_path, monkeypatch):
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.setenv("TMPDIR", str(tmp_path))  # the kernel's tempfile folders (02 and 04 keep theirs): the test's own
    if path.name == "08_mujoco.ipynb":
        pytest.importorskip("mujoco", reason="notebook 08 needs the [mujoco] extra")
    nb = nbformat.read(path, as_version=4)
    if path.name in PARAMETERS:
        _inject_parameters(nb, PARAMETERS[path.name])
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
