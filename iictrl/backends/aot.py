"""Ahead-of-time compiled single runs of the numba backend.

``compile_system(sys, backend='numba', ahead_of_time=True)`` compiles the
generated ``evaluate`` of :mod:`iictrl.backends.fused` and the Dormand-Prince
integrator of :mod:`iictrl.backends.integrators`, with that ``evaluate``
compiled into it (called directly, not through a C pointer), into a Python
extension module, with numba's ahead-of-time compiler ``numba.pycc``. The
module is kept in the private cache folder (:mod:`iictrl.backends.cache`)
and named by a digest of everything it is built from. A later process
imports it in milliseconds: it does not need numba's compiler, whose
start-up (type registries, about 0.3 s on the development machine) is
otherwise paid by every process that loads numba's on-disk cache.

What it computes is what the just-in-time path computes: the same source,
the same integrator, the same steps (``tests/test_aot.py`` compares the two
bit for bit). It serves the single-case paths (``iictrl.simulate`` with
``method='RK45'``, and the single evaluations of ``dynamics``/``output``);
batches run the just-in-time modules as before.

The costs, measured on the AHV loop (``benchmarks/run.py``): the first build
of a structure takes about 40 s (numba compiles the integrator with the
right-hand side inlined, then a C compiler builds the module), against
about 30 s for the just-in-time path's build and first run with empty
caches (the first run compiles the integrator, once per machine for every
loop). It needs a C compiler, Python's headers and setuptools, which
``numba.pycc`` imports (a Python 3.11 venv has it; from 3.12 it must be
installed). ``numba.pycc``
is marked *pending deprecation* by numba (since 0.57, with a replacement
announced but not released); numba's warning about it is silenced here,
since the choice is made knowingly and the just-in-time path stays the
default. If numba drops it, ``ahead_of_time=True`` raises ImportError and
nothing else changes.
"""

import functools
import hashlib
import importlib.machinery
import importlib.util
import inspect
import os
import shutil
import sys as _sys
import tempfile
import warnings

import numpy as np

from . import cache as _cache
from . import integrators as _integrators

__all__ = []          # internal: reached through compile_system

#: Signature of the exported ``evaluate`` (that of the generated function:
#: ``ok = evaluate(t, x, u, P, I, want_dx, z, dx)``, contiguous vectors).
EVALUATE_SIGNATURE = ("b1(f8, f8[::1], f8[::1], f8[::1], i8[::1], b1, "
                      "f8[::1], f8[::1])")

#: Signature of the exported ``run``: the arguments of
#: :func:`iictrl.backends.integrators.rk45_run` after ``rhs`` and ``nz``
#: (fixed in the module), returning ``(code, t)``.
RUN_SIGNATURE = ("Tuple((i8, f8))(f8[::1], f8[:, ::1], b1, f8[::1], f8, "
                 "f8, f8, f8[::1], i8[::1], f8[:, ::1], f8[::1], i8[::1])")

# the exported functions call the jitted ones, which keep their own
# options (error_model='numpy': a division by zero gives inf or NaN, as
# on the just-in-time path, for the guards to catch)
_RUN = """
def run(T, U, linear, x0, rtol, atol, max_step, P, I, X, trip, stats):
    return rk45_run(evaluate, {nbuf}, T, U, linear, x0, rtol, atol,
                    max_step, P, I, X, trip, stats)


def evaluate_export(t, x, u, P, I, want_dx, z, dx):
    return evaluate(t, x, u, P, I, want_dx, z, dx)
"""


@functools.lru_cache(maxsize=None)
def _fixed_parts():
    """What every module is also built from, the same for the whole
    process: the signatures, the wrappers, the integrator's source (read
    from its file once) and the versions of Python, numpy and numba."""
    import numba
    return (EVALUATE_SIGNATURE, RUN_SIGNATURE, _RUN,
            inspect.getsource(_integrators), numba.__version__,
            np.__version__, _sys.version)


def _digest(text, nbuf):
    """Name of the module of a generated source `text` (scratch length
    `nbuf`): a digest of the source and :func:`_fixed_parts`."""
    h = hashlib.sha256()
    for part in (text, str(nbuf)) + _fixed_parts():
        h.update(part.encode())
        h.update(b"\0")
    return "iictrl_aot_" + h.hexdigest()[:32]


def _suffix():
    return importlib.machinery.EXTENSION_SUFFIXES[0]


def _trusted(path):
    """A regular file (not a symlink) of this user with one link, not
    writable by group or others."""
    try:
        st = os.lstat(path)
    except OSError:
        return False
    return _cache.file_problem(st) is None


def _import(name, path):
    loader = importlib.machinery.ExtensionFileLoader(name, path)
    spec = importlib.util.spec_from_file_location(name, path, loader=loader)
    mod = importlib.util.module_from_spec(spec)
    loader.exec_module(mod)
    _sys.modules[name] = mod
    return mod


def cached(text, nbuf):
    """The module of `text` if this process or the cache folder has it,
    else None."""
    name = _digest(text, nbuf)
    if name in _sys.modules:
        return _sys.modules[name]
    folder = _cache.cache_dir()
    if folder is None:
        return None
    path = os.path.join(folder, name + _suffix())
    return _import(name, path) if _trusted(path) else None


def build(text, nbuf, module):
    """Compile the module of `text` (its loaded module `module`, from
    ``iictrl.backends.fused._load``), keep it in the cache folder
    (when there is one) and import it.

    Raises
    ------
    ImportError
        If ``numba.pycc`` cannot be imported (no setuptools, or a numba
        without it).
    RuntimeError
        If the compilation fails (the message says why; typically no C
        compiler or no Python headers).
    """
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")     # pycc's pending deprecation
            from numba.pycc import CC
    except ImportError as exc:
        raise ImportError(f"ahead_of_time=True needs numba.pycc, which "
                          f"cannot be imported ({exc}; it needs "
                          f"setuptools: pip install 'iictrl[aot]', and a "
                          f"numba that still has it); or use "
                          f"ahead_of_time=False") from exc
    name = _digest(text, nbuf)
    folder = _cache.cache_dir()
    ns = {"evaluate": module.evaluate, "rk45_run": _integrators.rk45_run}
    exec(_RUN.format(nbuf=int(nbuf)), ns)             # noqa: S102 (own)
    # built in a private folder of its own (mkdtemp: mode 0700), then
    # moved into place in one rename: another process never sees half
    # a module
    work = tempfile.mkdtemp(prefix=name + "-", dir=folder)
    try:
        cc = CC(name)
        cc.output_dir = work
        cc.output_file = name + _suffix()
        cc.verbose = False
        cc.export("run", RUN_SIGNATURE)(ns["run"])
        cc.export("evaluate", EVALUATE_SIGNATURE)(ns["evaluate_export"])
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                cc.compile()
        except Exception as exc:   # numba's, distutils' or the compiler's
            raise RuntimeError(
                f"ahead_of_time=True: building the extension module "
                f"failed: {type(exc).__name__}: {exc} (it needs a C "
                f"compiler and Python's headers; use ahead_of_time=False "
                f"for the just-in-time path)") from exc
        built = os.path.join(work, cc.output_file)
        os.chmod(built, 0o700)
        if folder is None:
            return _import(name, built)     # loaded: the file may go
        path = os.path.join(folder, name + _suffix())
        os.replace(built, path)
        return _import(name, path)
    finally:
        shutil.rmtree(work, ignore_errors=True)
