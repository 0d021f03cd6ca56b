"""The teaching notebooks (``notebooks/*.py``, jupytext percent scripts) run and are well formed.

Each notebook is executed the way a reader runs it: converted by jupytext and
run cell by cell in a real Jupyter kernel (nbclient, ipykernel), with the
kernel's own inline matplotlib backend and in a temporary working directory.
A first injected cell turns warnings into errors, and any output on the
kernel's stderr fails the test, so warnings that appear only in a kernel
(progress bars, display hooks) are caught, as ``filterwarnings = error``
catches them in the suite.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"
SCRIPTS = sorted(NOTEBOOKS.glob("[0-9][0-9]_*.py"))
CELL = re.compile(r"^# %%(?P<kind>.*)$")


def cells(path: Path) -> list[tuple[str, str]]:
    """The notebook's cells as (kind, source): kind is "markdown" or "code"."""
    out: list[tuple[str, list[str]]] = []
    for line in path.read_text(encoding="utf-8").splitlines():
        match = CELL.match(line)
        if match:
            kind = "markdown" if "[markdown]" in match["kind"] else "code"
            out.append((kind, []))
        elif out:
            out[-1][1].append(line)
    return [(kind, "\n".join(body)) for kind, body in out]


def test_the_six_notebooks_are_there():
    assert [p.name[:2] for p in SCRIPTS] == ["01", "02", "03", "04", "05", "06"]


def test_no_stored_outputs():
    """Notebooks live as .py scripts only; a stray .ipynb must carry no outputs."""
    import json

    for path in NOTEBOOKS.glob("*.ipynb"):
        doc = json.loads(path.read_text(encoding="utf-8"))
        for cell in doc.get("cells", []):
            assert not cell.get("outputs"), f"{path.name} has stored outputs; clear them"


@pytest.mark.parametrize("path", SCRIPTS, ids=lambda p: p.stem)
def test_notebook_structure(path: Path):
    text = path.read_text(encoding="utf-8")
    assert text.startswith("# ---\n# jupyter:\n#   jupytext:"), "missing the jupytext header"
    parsed = cells(path)
    assert parsed, "no '# %%' cells"
    assert parsed[0][0] == "markdown", (
        "a notebook opens with a markdown cell saying what it teaches"
    )
    assert "teaches" in parsed[0][1]
    exercises = [src for kind, src in parsed if kind == "markdown" and "# ## Exercises" in src]
    assert len(exercises) == 1, "a notebook ends with one 'Exercises' markdown section"
    numbered = re.findall(r"^# [0-9]\. ", exercises[0], flags=re.M)
    assert 2 <= len(numbered) <= 3, "two or three exercises"
    assert parsed[-1][0] == "markdown" and "# ## Exercises" in parsed[-1][1], (
        "the Exercises section is the last cell"
    )
    code = "\n".join(src for kind, src in parsed if kind == "code")
    assert "import otsil" in code
    prose = "\n".join(src for kind, src in parsed if kind == "markdown")
    assert re.search(r"\$\$.+?\$\$", prose, flags=re.S), "equations are written in LaTeX ($$...$$)"
    words = " ".join(prose.replace("#", " ").split())
    assert "Projective Shape Metamorphosis With Optimal Transport" in words, (
        "the notebook cites the paper by title"
    )


#: Run before the notebook's own cells: warnings raise, as in the test suite.
SETUP = (
    "import warnings\n"
    "warnings.simplefilter('error')\n"
    "# ipykernel's own shutdown handler warns; that is the kernel's business, not the notebook's\n"
    "warnings.filterwarnings('default', 'For consistency across implementations',"
    " PendingDeprecationWarning)"
)


def _stderr(nb) -> list[str]:
    return [
        out.get("text", "")
        for cell in nb.cells
        for out in cell.get("outputs", [])
        if out.get("output_type") == "stream" and out.get("name") == "stderr"
    ]


@pytest.mark.parametrize("path", SCRIPTS, ids=lambda p: p.stem)
def test_notebook_runs_in_a_kernel(path: Path, tmp_path: Path, monkeypatch):
    jupytext = pytest.importorskip("jupytext", reason="pip install -e '.[test]' (jupytext)")
    nbclient = pytest.importorskip("nbclient", reason="pip install -e '.[test]' (nbclient)")
    nbformat = pytest.importorskip("nbformat")
    # the kernel inherits the environment: give it Jupyter's own backend, not CI's Agg
    monkeypatch.delenv("MPLBACKEND", raising=False)
    monkeypatch.setenv("POT_BACKEND_DISABLE_PYTORCH", "1")
    nb = jupytext.read(path)
    nb.cells.insert(0, nbformat.v4.new_code_cell(SETUP))
    client = nbclient.NotebookClient(
        nb,
        kernel_name="python3",
        timeout=600,
        resources={"metadata": {"path": str(tmp_path)}},
    )
    try:
        client.execute()
    except nbclient.exceptions.CellExecutionError as err:
        pytest.fail(f"{path.name} failed in the kernel:\n{str(err)[-4000:]}")
    assert not _stderr(nb), f"{path.name} wrote to stderr:\n" + "\n".join(_stderr(nb))[-4000:]
    assert not any(tmp_path.iterdir()), "a notebook wrote files into its working directory"
