"""The module paths of iictrl 0.1, kept working for one release.

iictrl 0.2 groups its modules by role (the toolbox at the top level, the
execution backends in :mod:`iictrl.backends`, the plants in
:mod:`iictrl.plants`, the paper's studies in :mod:`iictrl.studies`). An
import of an old path, ``import iictrl.compiled`` or ``from
iictrl.campaign import run_campaign``, still gives the module, now under
its new name, with a DeprecationWarning naming it; the old paths go in
0.3. ``iictrl.trim`` is the trim function, as before; its module is
:mod:`iictrl.plants.ahv_trim` (the old module path was hidden by the
function).
"""

import importlib
import importlib.abc
import importlib.util
import sys
import warnings

__all__ = []          # internal

#: Old module path -> new module path.
MOVED = {
    "iictrl._ordered": "iictrl.backends.ordered",
    "iictrl._compiled_core": "iictrl.backends.core",
    "iictrl.compiled": "iictrl.backends.compiled",
    "iictrl.fused": "iictrl.backends.fused",
    "iictrl.kernels": "iictrl.backends.kernels",
    "iictrl._integrators": "iictrl.backends.integrators",
    "iictrl._elementwise": "iictrl.backends.elementwise",
    "iictrl._cache": "iictrl.backends.cache",
    "iictrl.openloop": "iictrl.plants.ahv_openloop",
    "iictrl.ahv_control": "iictrl.studies.ahv_control",
    "iictrl.campaign": "iictrl.studies.campaign",
    "iictrl.compare": "iictrl.studies.compare",
    "iictrl.faults": "iictrl.studies.faults",
    "iictrl.laws": "iictrl.studies.laws",
    "iictrl.reproduce": "iictrl.studies.reproduce",
}


def moved_module(old):
    """The module at its new path, with the DeprecationWarning."""
    new = MOVED[old]
    warnings.warn(f"{old} moved to {new} in iictrl 0.2; the old path goes "
                  f"in 0.3", DeprecationWarning, stacklevel=3)
    return importlib.import_module(new)


class _OldPaths(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Import hook of the old paths: the module found is the moved one
    (one module object under both names)."""

    def find_spec(self, name, path=None, target=None):
        if name in MOVED:
            return importlib.util.spec_from_loader(name, self)
        return None

    def create_module(self, spec):
        return moved_module(spec.name)

    def exec_module(self, module):
        pass                  # executed already, under its new name


def install():
    """Add the hook to ``sys.meta_path`` (once)."""
    if not any(isinstance(f, _OldPaths) for f in sys.meta_path):
        sys.meta_path.append(_OldPaths())
