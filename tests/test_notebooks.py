"""Execute the notebooks (with the fast switch IICTRL_FAST=1) under the
inline backend a reader's Jupyter uses, and check that every cell that
draws shows its figure (a helper that switched the backend would leave the
cell without an image, and the notebook would still run)."""

import pathlib
import re

import pytest

NOTEBOOKS = sorted((pathlib.Path(__file__).parent.parent / "notebooks")
                   .glob("*.ipynb"))

#: A cell that calls one of these draws a figure.
DRAWS = re.compile(r"\bplot_\w+\(|\bplt\.(subplots|figure)\(|\.plot\(")


def _draws(source):
    """Whether a cell draws in fast mode (a cell that starts with ``if not
    FAST:`` runs its study, and draws, in full mode only)."""
    return bool(DRAWS.search(source)) and not source.lstrip().startswith(
        "if not FAST")


def _images(cell):
    return sum("image/png" in out.get("data", {})
               for out in cell.get("outputs", []))


@pytest.mark.slow
@pytest.mark.notebook
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_executes_and_shows_its_figures(path, monkeypatch):
    import nbclient
    import nbformat
    monkeypatch.setenv("IICTRL_FAST", "1")
    monkeypatch.setenv("MPLBACKEND",
                       "module://matplotlib_inline.backend_inline")
    nb = nbformat.read(path, as_version=4)
    client = nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                                     resources={"metadata": {
                                         "path": str(path.parent)}})
    client.execute()
    code = [c for c in nb.cells if c.cell_type == "code"]
    errors = [out for c in code for out in c.get("outputs", [])
              if out.output_type == "error"]
    assert not errors
    missing = [i for i, c in enumerate(code)
               if _draws(c.source) and _images(c) == 0]
    assert not missing, f"code cells {missing} draw but show no figure"


def test_there_are_notebooks():
    assert any(p.name == "01_mds.ipynb" for p in NOTEBOOKS)


def test_the_figure_check_sees_a_cell_without_its_image():
    cell = {"source": "fig = plot_mds_figure(r, s)", "outputs": [
        {"output_type": "stream", "text": "done"}]}
    assert _draws(cell["source"]) and _images(cell) == 0
    assert not _draws("if not FAST:\n    plot_mds_figure(r, s)")
    cell["outputs"].append({"output_type": "display_data",
                            "data": {"image/png": "..."}})
    assert _images(cell) == 1


def _executor():
    import importlib.util
    path = NOTEBOOKS[0].parent / "execute.py"
    spec = importlib.util.spec_from_file_location("nb_execute", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_runtime_line_keeps_the_other_mode():
    ex = _executor()
    text = "# Title\n\nSome words."
    one = ex.runtime_line(text, "fast", 12.4, "2026-12-18")
    assert one.endswith("*Runtime on a 2-core machine: full not measured, "
                        "fast 12 s (measured 2026-12-18).*")
    two = ex.runtime_line(one, "full", 241.0, "2026-12-19")
    assert two.count("*Runtime") == 1 and two.startswith("# Title")
    assert "full 241 s, fast 12 s (measured 2026-12-19)" in two


@pytest.mark.slow
@pytest.mark.notebook
def test_the_executor_stores_figures_and_the_runtime(tmp_path):
    """notebooks/execute.py on a copy of the shortest notebook: outputs
    with images are written into the file, and its runtime line."""
    import shutil

    import nbformat
    ex = _executor()
    src = next(p for p in NOTEBOOKS if p.name.startswith("03_"))
    copy = tmp_path / src.name
    shutil.copy(src, copy)
    wall = ex.execute(copy, fast=True, timeout=600)
    nb = nbformat.read(copy, as_version=4)
    first = next(c for c in nb.cells if c.cell_type == "markdown")
    assert f"fast {wall:.0f} s" in first.source
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert all(c.get("execution_count") for c in code)
    drawing = [c for c in code if _draws(c.source)]
    assert all(_images(c) for c in drawing)


#: The longest a notebook may run in full mode on a 2-core machine [s].
FULL_LIMIT_S = 300

#: A runtime line of execute.py, both modes measured.
_RUNTIME = re.compile(r"\*Runtime on a 2-core machine: full (\d+) s, "
                      r"fast (\d+) s \(measured [0-9-]+\)\.\*")


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_a_committed_notebook_holds_its_full_run(path):
    """What a reader sees on the repository page: every code cell ran
    (no error), every cell that draws holds its figure (full mode: the
    cells under ``if not FAST`` too), and the first cell states both
    runtimes, the full one within FULL_LIMIT_S."""
    import nbformat
    nb = nbformat.read(path, as_version=4)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert all(c.get("execution_count") for c in code), \
        "run python notebooks/execute.py to store the outputs"
    assert not [out for c in code for out in c.get("outputs", [])
                if out.output_type == "error"]
    missing = [i for i, c in enumerate(code)
               if DRAWS.search(c.source) and _images(c) == 0]
    assert not missing, f"code cells {missing} draw but hold no figure"
    first = next(c for c in nb.cells if c.cell_type == "markdown")
    m = _RUNTIME.search(first.source)
    assert m, "the first cell states no runtime of both modes"
    assert int(m.group(1)) <= FULL_LIMIT_S
    assert 'FAST = os.environ.get("IICTRL_FAST") == "1"' in "".join(
        c.source for c in code)
