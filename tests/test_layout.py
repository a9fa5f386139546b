"""The package's layout: no import cycles between its modules.

Every import counts, at module level and inside functions (a deferred
import hides a cycle from Python's import machinery, not from a reader).
Importing a parent package (``from . import x`` inside ``iictrl/`` reaches
``iictrl/__init__``) is not an edge: a package imports its own modules.
"""

import ast
import pathlib

import pytest

PACKAGE = pathlib.Path(__file__).parent.parent / "iictrl"


def _modules():
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _imports(name, path, modules):
    """Modules of the package that module `name` imports."""
    is_pkg = path.name == "__init__.py"
    package = name if is_pkg else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")
                anchor = anchor[:len(anchor) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                found.add(sub if sub in modules else base)
    return {m for m in found if m in modules and m != name
            and not name.startswith(m + ".")}


def _cycles(graph):
    """Strongly connected components with more than one module."""
    order, low, stack, on_stack, comps = {}, {}, [], set(), []

    def visit(v):
        order[v] = low[v] = len(order)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in order:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], order[w])
        if low[v] == order[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                comps.append(sorted(comp))

    for v in sorted(graph):
        if v not in order:
            visit(v)
    return comps


def test_the_cycle_finder_finds_a_cycle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert _cycles(graph) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycles_in_the_package():
    modules = _modules()
    assert "iictrl.backends.compiled" in modules
    assert "iictrl.plants.ahv" in modules
    graph = {name: _imports(name, path, modules)
             for name, path in modules.items()}
    # the edges the check relies on are seen (module-level and deferred)
    assert "iictrl.backends.fused" in graph["iictrl.backends.compiled"]
    assert "iictrl.studies.laws" in graph["iictrl.studies.campaign"]
    assert _cycles(graph) == []


def test_the_top_level_holds_the_toolbox():
    """The generic toolbox at the top; backends, plants and the paper's
    studies in packages named for them."""
    top = sorted(p.stem for p in PACKAGE.glob("*.py")
                 if not p.stem.startswith("_"))
    assert top == ["adaptive", "backstepping", "cli", "design", "errors",
                   "fastsys", "fault_injection", "filters", "frames",
                   "law_comparison", "margins", "metrics", "montecarlo",
                   "plotting", "simulation", "store", "uncertainty",
                   "wiring", "worstcase"]
    assert sorted(p.name for p in PACKAGE.iterdir() if p.is_dir()
                  and (p / "__init__.py").exists()) == [
        "backends", "plants", "studies"]


def test_the_campaign_machinery_does_not_know_the_studies():
    """Campaigns, stores, uncertainty and metrics serve any loop: none of
    them imports the paper's studies or plants (the studies import
    them)."""
    modules = _modules()
    for name in ("iictrl.montecarlo", "iictrl.store", "iictrl.uncertainty",
                 "iictrl.metrics"):
        deps = _imports(name, modules[name], modules)
        assert not [d for d in deps if d.startswith(("iictrl.studies",
                                                     "iictrl.plants"))], name
    assert "iictrl.montecarlo" in _imports(
        "iictrl.studies.campaign", modules["iictrl.studies.campaign"],
        modules)


def test_old_module_paths_still_work_with_a_deprecation():
    import importlib
    import sys

    import pytest
    from iictrl._moved import MOVED
    for old, new in MOVED.items():
        sys.modules.pop(old, None)
        with pytest.warns(DeprecationWarning, match=new.replace(".", r"\.")):
            mod = importlib.import_module(old)
        assert mod is importlib.import_module(new)


def test_trim_is_the_function_and_its_module_has_a_name_of_its_own():
    import iictrl
    import iictrl.plants.ahv_trim as module
    assert iictrl.trim is module.trim and callable(iictrl.trim)


def test_the_version_is_written_once():
    """pyproject.toml reads the version from iictrl/__init__.py (and the
    installed metadata agrees), so a release changes one line."""
    import importlib.metadata
    import re
    tomllib = pytest.importorskip("tomllib")        # Python >= 3.11

    import iictrl
    root = PACKAGE.parent
    project = tomllib.loads((root / "pyproject.toml").read_text())
    assert "version" not in project["project"]
    assert "version" in project["project"]["dynamic"]
    assert project["tool"]["setuptools"]["dynamic"]["version"] == {
        "attr": "iictrl.__version__"}
    cff = (root / "CITATION.cff").read_text()
    assert not re.search(r"^version:", cff, re.M)
    assert importlib.metadata.version("iictrl") == iictrl.__version__


def test_no_module_of_the_package_selects_a_matplotlib_backend():
    """The user's backend (a notebook's inline one) is theirs: only the
    command line, which writes files, picks ``Agg``."""
    offenders = [str(p.relative_to(PACKAGE)) for p in PACKAGE.rglob("*.py")
                 if "matplotlib.use(" in p.read_text()
                 and p.name != "cli.py"]
    assert offenders == []


def test_the_public_functions_carry_type_hints():
    """Every public function of the top level has resolvable annotations,
    a return type among them (PEP 561: the package ships py.typed)."""
    import inspect
    import typing

    import iictrl
    assert (PACKAGE / "py.typed").exists()
    # pandas is imported for type checkers only (an optional extra)
    extra = {"pandas": pytest.importorskip("pandas")}
    missing = []
    for name in iictrl.__all__:
        obj = getattr(iictrl, name)
        if inspect.isfunction(obj):
            hints = typing.get_type_hints(obj, localns=extra)
            if "return" not in hints:
                missing.append(name)
    assert missing == []
