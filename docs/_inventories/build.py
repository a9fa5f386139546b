"""Write the intersphinx inventories the documentation links through.

The documentation is built without network access (CI machines have
none), so the inventories of the projects it links to are kept here,
small, for the names iictrl's pages use. Each name is checked to exist
in the installed package before it is written, so an inventory never
promises a page for a name the installed version lacks.

Run ``python docs/_inventories/build.py`` after adding a name; the
``.inv`` files are in the Sphinx inventory format, version 2.
"""

import importlib
import pathlib
import zlib

HERE = pathlib.Path(__file__).resolve().parent

# project -> (version of the installed package's module, base URL, names)
# names: (full name, role, uri relative to the base URL; "$" = the name
# [, display name]); the glossary terms and labels are those numpydoc's
# default type aliases point to (sequence, array_like, bool, callable)
_PY = "library/"


def _control():
    gen = "generated/$.html#$"
    classes = ["NonlinearIOSystem", "InterconnectedSystem", "StateSpace",
               "TransferFunction", "InputOutputSystem", "TimeResponseData",
               "FrequencyResponseData", "OperatingPoint"]
    funcs = ["interconnect", "input_output_response", "linearize",
             "find_operating_point", "nlsys", "ss", "tf", "pade",
             "step_info", "stability_margins", "frequency_response",
             "feedback", "disk_margins", "bode_plot", "nyquist_plot",
             "summing_junction", "margin", "poles", "zeros"]
    rows = [(f"control.{c}", "py:class", gen) for c in classes]
    rows += [(f"control.{f}", "py:function", gen) for f in funcs]
    # the classes under the module paths autodoc reports for bases
    for mod, c in (("nlsys", "NonlinearIOSystem"),
                   ("nlsys", "InterconnectedSystem"),
                   ("statesp", "StateSpace"), ("iosys", "InputOutputSystem"),
                   ("timeresp", "TimeResponseData"),
                   ("xferfcn", "TransferFunction")):
        rows.append((f"control.{mod}.{c}", "py:class",
                     f"generated/control.{c}.html#control.{c}"))
    return rows


PROJECTS = {
    "control": ("python-control", "control",
                "https://python-control.readthedocs.io/en/{version}/",
                _control()),
    "numpy": ("NumPy", "numpy", "https://numpy.org/doc/stable/", [
        ("numpy.ndarray", "py:class", "reference/generated/$.html#$"),
        ("numpy.dtype", "py:class", "reference/generated/$.html#$"),
        ("numpy.linspace", "py:function", "reference/generated/$.html#$"),
        ("numpy.interp", "py:function", "reference/generated/$.html#$"),
        ("numpy.percentile", "py:function", "reference/generated/$.html#$"),
        ("numpy.errstate", "py:class", "reference/generated/$.html#$"),
        ("numpy.random.Generator", "py:class",
         "reference/random/generator.html#$"),
        ("numpy.random.default_rng", "py:function",
         "reference/random/generator.html#$"),
        ("numpy.typing.ArrayLike", "py:data", "reference/typing.html#$"),
        ("array_like", "std:term", "glossary.html#term-array_like",
         "array_like"),
    ]),
    "scipy": ("SciPy", "scipy", "https://docs.scipy.org/doc/scipy/", [
        ("scipy.integrate.solve_ivp", "py:function",
         "reference/generated/$.html#$"),
        ("scipy.integrate.RK45", "py:class", "reference/generated/$.html#$"),
        ("scipy.optimize.least_squares", "py:function",
         "reference/generated/$.html#$"),
        ("scipy.optimize.root", "py:function",
         "reference/generated/$.html#$"),
    ]),
    "pandas": ("pandas", None, "https://pandas.pydata.org/docs/", [
        ("pandas.DataFrame", "py:class", "reference/api/$.html#$"),
    ]),
    "python": ("Python", None, "https://docs.python.org/3/", [
        ("collections.abc.Mapping", "py:class",
         _PY + "collections.abc.html#$"),
        ("collections.abc.Sequence", "py:class",
         _PY + "collections.abc.html#$"),
        ("collections.abc.Callable", "py:class",
         _PY + "collections.abc.html#$"),
        ("os.PathLike", "py:class", _PY + "os.html#$"),
        ("concurrent.futures.Executor", "py:class",
         _PY + "concurrent.futures.html#$"),
        ("concurrent.futures.ProcessPoolExecutor", "py:class",
         _PY + "concurrent.futures.html#$"),
        ("concurrent.futures.ThreadPoolExecutor", "py:class",
         _PY + "concurrent.futures.html#$"),
        ("pickle", "py:module", _PY + "pickle.html#module-pickle"),
        ("sqlite3", "py:module", _PY + "sqlite3.html#module-sqlite3"),
        ("tomllib", "py:module", _PY + "tomllib.html#module-tomllib"),
        ("logging.Logger", "py:class", _PY + "logging.html#$"),
        ("warnings.warn", "py:function", _PY + "warnings.html#$"),
        ("dataclasses.dataclass", "py:function",
         _PY + "dataclasses.html#$"),
        ("dataclasses.replace", "py:function", _PY + "dataclasses.html#$"),
        ("ValueError", "py:exception", _PY + "exceptions.html#$"),
        ("TypeError", "py:exception", _PY + "exceptions.html#$"),
        ("KeyError", "py:exception", _PY + "exceptions.html#$"),
        ("RuntimeError", "py:exception", _PY + "exceptions.html#$"),
        ("KeyboardInterrupt", "py:exception", _PY + "exceptions.html#$"),
        ("UserWarning", "py:exception", _PY + "exceptions.html#$"),
        ("float", "py:class", _PY + "functions.html#$"),
        ("int", "py:class", _PY + "functions.html#$"),
        ("str", "py:class", _PY + "stdtypes.html#$"),
        ("bool", "py:class", _PY + "functions.html#$"),
        ("dict", "py:class", _PY + "stdtypes.html#$"),
        ("list", "py:class", _PY + "stdtypes.html#$"),
        ("tuple", "py:class", _PY + "stdtypes.html#$"),
        ("None", "py:data", _PY + "constants.html#$"),
        ("True", "py:data", _PY + "constants.html#$"),
        ("False", "py:data", _PY + "constants.html#$"),
        ("callable", "py:function", _PY + "functions.html#$"),
        ("sequence", "std:term", "glossary.html#term-sequence", "sequence"),
        ("mapping", "std:term", "glossary.html#term-mapping", "mapping"),
        ("iterable", "std:term", "glossary.html#term-iterable", "iterable"),
        ("bltin-boolean-values", "std:label",
         _PY + "stdtypes.html#bltin-boolean-values", "Boolean Values"),
    ]),
}


def lookup(name):
    """The object a dotted name names (a module, or an attribute path of
    one, submodules imported on the way), or None."""
    parts = name.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:cut]))
        except ImportError:
            continue
        try:
            for attr in parts[cut:]:
                obj = getattr(obj, attr)
        except AttributeError:
            return None
        return obj
    return None


def _exists(name, package):
    """The name is in the installed package (always true without one)."""
    return package is None or lookup(name) is not None


def build(key):
    project, package, base, rows = PROJECTS[key]
    version = ""
    if package is not None:
        version = importlib.import_module(package).__version__
    lines = []
    for name, role, uri, *shown in rows:
        if role.startswith("py:") and not _exists(name, package):
            raise SystemExit(f"{key}: {name} is not in the installed "
                             f"{package} {version}")
        lines.append(f"{name} {role} 1 {uri.replace('$', name)} "
                     f"{shown[0] if shown else '-'}")
    head = (f"# Sphinx inventory version 2\n# Project: {project}\n"
            f"# Version: {version}\n"
            f"# The remainder of this file is compressed using zlib.\n")
    body = zlib.compress(("\n".join(sorted(lines)) + "\n").encode())
    (HERE / f"{key}.inv").write_bytes(head.encode() + body)
    return base.format(version=version)


if __name__ == "__main__":
    for k in PROJECTS:
        print(k, build(k))
