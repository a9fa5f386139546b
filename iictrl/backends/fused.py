"""One generated, numba-compiled right-hand side per interconnection.

``compile_system(sys, backend='numba')`` (optional extra ``iictrl[fast]``)
goes one step beyond :mod:`iictrl.backends.compiled`: the wiring resolved
there is written out as the source of one function that evaluates every
block's equations in dependency order, with the gathers between them;
numba compiles it to machine code. The equations are the blocks' own
functions, the same the numpy paths run (written once, elementwise:
:mod:`iictrl.backends.elementwise`), traced into the source (below) or,
where they cannot be, compiled with the plain helpers they call;
python-control's linear blocks use :mod:`iictrl.backends.kernels`. The
block diagram stays the model: the generated code is derived from the
interconnection's own maps and from each block's declared functions
(``Block(kernel=...)``, and
:class:`~iictrl.backends.ordered.RegressorKernel` for the regressors of a
:class:`~iictrl.backstepping.StrictFeedbackModel`; a user's blocks and
regressors get theirs from :func:`iictrl.fast_nlsys` and
:func:`iictrl.regressor`). Kernels are function objects, set in the
generated module's namespace; the source names each with a digest of its
code (``_fingerprint``), so a changed kernel is a new source. The
integrators of :mod:`iictrl.backends.integrators` call it, through its C
wrapper ``evaluate_c``, for whole single runs (``method='RK45'``) and
batches case by case. A second module, generated at the first lockstep
batch, holds ``evaluate_batch`` (wrapper ``evaluate_batch_c``): it takes
every array with a last axis over the cases of a slice and serves the
lockstep batches (a kernel that is called rather than traced runs over
the rows as it is; the linear blocks and the guard have twins in
:mod:`iictrl.backends.kernels`).
`StateSpace` blocks need nothing.

Each kernel is first traced (:mod:`iictrl.backends.trace`): run once in
Python for the block's structure, its floating-point operations are
written into the generated function as straight-line code, in their
order, with every number still read from the parameter vector at run
time (the same bits as the kernel compiled as it is; no loop over a
layout, no call). In ``evaluate_batch`` that code runs in a loop over the
cases, one case's values at a time, so the lockstep batch makes no
temporary rows. A kernel whose course depends on a run-time value (a
branch on a state or a parameter) is called instead, compiled by numba as
written.

The source depends only on the structure (sizes, offsets, which kernels,
the adaptive laws' layouts);
every number (gains, ΔC, wiring indices) is passed in at run time. It is
written to a cache directory (``IICTRL_CACHE_DIR``, default
``~/.cache/iictrl``), named by its hash, so numba's on-disk cache
serves later sessions and processes: the first compilation of a new
structure takes seconds (measured in ``benchmarks/run.py``), later ones
load in well under a second.

Guards are kept: every signal and derivative is checked finite on each
call, and each controller's |ĝ_i| >= g_min. When a check fails, the call
is replayed on the numpy path of
:class:`~iictrl.backends.compiled.CompiledSystem`, which raises the usual
named error (time, block, signal); if the numpy path does not fail, its
result is used (the two differ only by rounding).
In the compiled integrator a failed check is a trip (the step is rejected,
or the run stops where the solution reaches it) and the evaluation that
stopped the run is replayed on the numpy path for its named error.
"""

import concurrent.futures as cf
import functools
import glob
import hashlib
import importlib
import importlib.util
import inspect
import logging
import os
import sys as _sys
import types
import warnings
import weakref

import numpy as np

from . import cache as _cache
from .ordered import block_kernel, regressor_kernel
from ..backstepping import find_law, ii_law, ii_work_rows
from .core import CompiledSystem
from ..errors import NonFiniteSignalError, SimulationError

__all__ = ["FusedSystem", "numba_available", "cache_dir"]

_log = logging.getLogger("iictrl")

#: Fewest cases per thread for which ``simulate_batch(lockstep=None)``
#: integrates a slice in lockstep: one lockstep call has a fixed cost (the
#: row gathers, one loop per traced kernel) that fewer cases do not pay
#: back. Measured on the AHV loop with traced kernels (2026-12-18, µs a
#: case and RK4 call, lockstep against case by case): 0.98 / 0.62 for 4
#: cases, 0.74 / 0.68 for 8, 0.61 / 0.71 for 16, 0.56 / 0.72 for 32.
LOCKSTEP_MIN_CASES = 16

#: Most cases integrated together in one lockstep slice: a thread with more
#: takes them in slices of this size, whose working set stays in the
#: cache (measured on the AHV loop, 2026-12-18: 0.66 µs a case and
#: right-hand side for 64 cases, 0.98 µs for 256). A lockstep function is
#: generated for one slice width (``_slice_width``; a shorter slice
#: padded with copies of its first case): this one for a full slice.
#: User-mode cycles of 128 AHV cases for 59.5 s
#: (``perf stat``, 2026-12-21; instructions in brackets): width 8
#: 5.6e9 (16.1e9), 16 7.2e9 (10.3e9), 32 5.7e9 (7.9e9), 64 4.1e9
#: (7.2e9), 128 6.3e9 (6.9e9); the cycles vary by about 20 % between runs
#: of one width on this shared machine, the instructions do not.
LOCKSTEP_MAX_CASES = 64


def _slice_width(cases):
    """Width of the lockstep function for slices of at most `cases`
    cases: the next power of two from 8 (a slice pads at most to twice
    its cases, and a system has at most four such functions), at most
    :data:`LOCKSTEP_MAX_CASES`."""
    width = 8
    while width < cases:
        width *= 2
    return min(width, LOCKSTEP_MAX_CASES)


def numba_available():
    """True when numba can be imported (extra ``iictrl[fast]``)."""
    return importlib.util.find_spec("numba") is not None


def cache_dir():
    """Directory of the generated sources and numba's cache, or None when
    the run is uncached (see :mod:`iictrl.backends.cache`:
    ``IICTRL_CACHE_DIR``, else ``~/.cache/iictrl``, created 0700 and used
    only when private to the current user; a private temporary folder if
    the home is not writable)."""
    return _cache.cache_dir()


def _resolve(ref, what, form="kernel"):
    """The kernel a block declares: a function object (numba-jitted, or a
    plain Python function, which is jitted here in the `form` of
    :func:`_jitted`), or, deprecated, a ``'module:function'`` string."""
    if isinstance(ref, str):
        if ref.count(":") != 1:
            raise ValueError(f"{what}: a kernel is a function (or, "
                             f"deprecated, 'module:function'), got {ref!r}")
        warnings.warn(f"{what}: naming a kernel by the string {ref!r} is "
                      f"deprecated; pass the function itself",
                      DeprecationWarning, stacklevel=4)
        mod, name = ref.split(":")
        ref = getattr(importlib.import_module(mod), name)
    if not callable(ref):
        raise TypeError(f"{what}: a kernel must be a function, got "
                        f"{type(ref).__name__}")
    return _jitted(ref, form)


#: Plain functions given as kernels or called by them, and their
#: dispatchers: {function: {form: dispatcher}} (each jitted once).
_JITTED = weakref.WeakKeyDictionary()


def _jitted(fun, form="kernel"):
    """`fun` as a numba dispatcher: jitted here, once per `form`, if it is
    a plain function (a dispatcher is returned as it is); the plain
    functions it calls are jitted with it.

    `form` is 'kernel' (its helpers called: the lockstep batch's kernels,
    where inlining the helpers was measured slower over rows, 1.18 against
    1.02 µs a case for the AHV loop), 'case' (a single-case kernel, its
    helpers inlined: the AHV loop's right-hand side 14 % faster, the same
    bits) or 'inline' (such a helper, inlined where it is called).
    """
    from numba.core.registry import CPUDispatcher
    if isinstance(fun, CPUDispatcher):
        return fun
    forms = _JITTED.setdefault(fun, {})
    if form not in forms:
        from numba import njit
        inline = {"inline": "always"} if form == "inline" else {}
        forms[form] = njit(nogil=True, error_model="numpy", **inline)(
            _with_jitted_helpers(fun, "kernel" if form == "kernel"
                                 else "inline"))
    return forms[form]


def _as_written(fun):
    """The plain Python function behind a dispatcher (for one made by
    :func:`_jitted`, the function as written, whose helpers are plain
    too), for checks that need no compilation."""
    py = getattr(fun, "py_func", fun)
    return getattr(py, "__wrapped__", py)


def _code_names(code):
    """Global names a code object (and the code nested in it) reads."""
    names = set(code.co_names)
    for const in code.co_consts:
        if inspect.iscode(const):
            names |= _code_names(const)
    return names


def _with_jitted_helpers(fun, form="kernel"):
    """`fun`, or a copy of it whose globals hold the jitted versions (in
    the `form` of :func:`_jitted`) of the plain Python functions it calls
    (helpers written once for numpy and numba: numba compiles a call only
    to a jitted function)."""
    glb = getattr(fun, "__globals__", None)
    if glb is None:
        return fun
    subs = {}
    for name in _code_names(fun.__code__):
        val = glb.get(name)
        if inspect.isfunction(val) and val is not fun and not (
                val.__module__ or "").startswith(("numpy", "numba")):
            subs[name] = _jitted(val, form)
    if not subs:
        return fun
    copy = types.FunctionType(fun.__code__, {**glb, **subs}, fun.__name__,
                              fun.__defaults__, fun.__closure__)
    copy.__qualname__, copy.__module__ = fun.__qualname__, fun.__module__
    copy.__doc__ = fun.__doc__
    copy.__wrapped__ = fun           # the function as written
    return copy


def _fingerprint(fun, seen=None):
    """A digest of what a kernel's compiled code depends on: the source
    file of its module (for a function in a module file; its helpers are
    there too) or its own source or bytecode, with the kernels and
    constants it reads as globals. It is written into the generated
    source, so a changed kernel gives a new file and numba's cache never
    serves stale code (a helper reached only through another helper's
    module attribute, ``mod.f``, is not followed)."""
    seen = set() if seen is None else seen
    py = getattr(fun, "py_func", fun)
    if id(py) in seen:
        return ""
    seen.add(id(py))
    h = hashlib.sha256(f"{py.__module__}.{py.__qualname__}".encode())
    module = _sys.modules.get(py.__module__)
    path = getattr(module, "__file__", None) or ""
    if path.endswith(".py") and os.path.isfile(path):
        with open(path, "rb") as fh:
            h.update(fh.read())
    else:
        try:
            h.update(inspect.getsource(py).encode())
        except (OSError, TypeError):
            h.update(py.__code__.co_code)
            h.update(repr(py.__code__.co_consts).encode())
    # what it reads as globals: helpers (in other modules too), constants
    for name in py.__code__.co_names:
        val = py.__globals__.get(name)
        if hasattr(val, "py_func") or inspect.isfunction(val):
            h.update(_fingerprint(val, seen).encode())
        elif isinstance(val, (int, float, complex, bool, tuple, str)):
            h.update(repr(val).encode())
        elif isinstance(val, np.ndarray):
            h.update(val.tobytes())
    return h.hexdigest()[:16]


def _nested(at, shape, leaf):
    """Nested tuples of ``leaf(k)`` for k = at, at + 1, ... with `shape`
    (row-major)."""
    if len(shape) == 1:
        return tuple(leaf(at + i) for i in range(shape[0]))
    step = int(np.prod(shape[1:], dtype=int))
    return tuple(_nested(at + i * step, shape[1:], leaf)
                 for i in range(shape[0]))


def _tuple_source(at, shape, P="P"):
    """Source of the nested tuple of P[at:] with `shape` (row-major)."""
    def text(t):
        return "(" + "".join(text(e) + ", " for e in t) + ")" if \
            isinstance(t, tuple) else t
    return text(_nested(at, shape, lambda k: f"{P}[{k}]"))


def _fields(fields, p0):
    """``[(shape, start in P, kind)]`` of a kernel's named parameters
    laid out from P[p0] (kind: 'scalar', 'tuple' or 'array'), and the
    end."""
    out, at = [], p0
    for field in fields:
        shape = tuple(field[1])
        kind = ("scalar" if shape == () else
                "tuple" if field[2:] == ("tuple",) else "array")
        out.append((shape, at, kind))
        at += int(np.prod(shape, dtype=int))
    return out, at


@functools.lru_cache(maxsize=None)
def _batch_twins():
    """Kernels whose lockstep-batch form is another function (the linear
    blocks' and the guard's; every other kernel is written elementwise
    and takes rows over cases as it is); made once, at the first batch
    source (importing the kernels needs numba)."""
    from . import kernels
    return {kernels.linear_update: kernels.linear_update_batch,
            kernels.linear_output: kernels.linear_output_batch,
            kernels.all_finite: kernels.finite_columns}


class _Source:
    """Accumulates the generated module (internal)."""

    def __init__(self, batch=False, width=None):
        # batch: the source of ``evaluate_batch`` (the cases of a slice in
        # lockstep, on the last axis of every array) instead of
        # ``evaluate``, for slices of `width` cases exactly
        self.batch = batch
        self.width = width
        self.prefix = "_b" if batch else "_"
        self.case_params = []   # (start, stop) in P the batch reads per case
        self.objects = {}       # alias -> kernel (a numba dispatcher)
        self.aliases = {}       # id(kernel) -> alias
        self.records = []       # namedtuple types of kernels' parameters
        self.lines = []
        self.P = []             # float parameter pieces
        self.I = []             # int pieces
        self.np = 0
        self.ni = 0
        self.regressors = []    # (RegressorKernel, size, label) to check
        self.checks = []        # (alias, label, sizes, p source, size)
        self.sizes = (0, 0, 0)  # states, inputs, signals
        self.block_params = {}  # block name -> (P start, stop, kernels)
        self.nwork = 0          # scratch entries after the signals in z
        self.uoff = {}          # block index -> offset of its inputs in z
        self.ntapes = 0         # traced kernels so far
        self.decls = {}         # name -> view or record, defined if used
        self.used = set()

    def fn(self, ref, what):
        # a single case: the kernel with its helpers inlined
        fun = _resolve(ref, what, "kernel" if self.batch else "case")
        if self.batch:
            fun = _batch_twins().get(fun, fun)
        alias = self.aliases.get(id(fun))
        if alias is None:
            alias = f"{self.prefix}k{len(self.objects)}"
            self.aliases[id(fun)] = alias
            self.objects[alias] = fun
        return alias

    def tape(self):
        """A new :class:`trace.Tape` (names unique in the function)."""
        from . import trace as tr
        self.ntapes += 1
        return tr.Tape(f"v{self.ntapes}_")

    def el(self, arr, k):
        """Source of entry `k` of the array `arr` of one case (in the batch,
        of case ``c`` of the loop over cases: read through the flat view
        of `arr`, at a literal offset, see :meth:`header`)."""
        if not self.batch:
            return f"{arr}[{k}]"
        self.used.add(f"{arr}f")
        at = int(k) * self.width
        return f"{arr}f[{at} + c]" if at else f"{arr}f[c]"

    def leaves(self, tape, arr, ks):
        """Traced values of the entries `ks` of `arr` (one case's)."""
        from . import trace as tr
        return tr.leaves(tape, [self.el(arr, k) for k in ks])

    def sym_params(self, tape, p0, p1, fields, values=None):
        """The traced form of the parameter argument that :meth:`params`
        wrote for P[p0:p1]: the vector (its first entries concrete where
        `values` gives them: the sizes heading a linear block's), or the
        namedtuple of `fields` (per case in the batch)."""
        from . import trace as tr
        if fields is None:
            v = tr.leaves(tape, [f"P[{k}]" for k in range(p0, p1)])
            for k, val in enumerate(values or ()):
                v[k] = val
            return v
        P = "Pc" if self.batch else "P"

        def leaf(k):
            return tape.leaf(self.el(P, k))
        parts = []
        for shape, at, kind in _fields(fields, p0)[0]:
            if kind == "scalar":
                parts.append(leaf(at))
            elif kind == "tuple":
                parts.append(_nested(at, shape, leaf))
            else:
                size = int(np.prod(shape, dtype=int))
                parts.append(tr.leaves(tape, [self.el(P, k) for k in range(
                    at, at + size)]).reshape(shape))
        from .elementwise import record_type
        return record_type("p", tuple(f[0] for f in fields))(*parts)

    def emit_traced(self, tape, outs, keep, tail, indent=""):
        """Emit recorded straight-line code (:func:`trace.render`), then
        `tail` (lines); in the batch, inside a loop over the cases of its
        own (one loop for every traced kernel was measured faster than
        one loop for all: 0.47-0.51 against 0.67-0.84 µs a case for the
        AHV loop, probably because the code of all its kernels together
        does not stay in the instruction cache)."""
        from . import trace as tr
        inner = "    " + indent
        if self.batch:
            self.emit(f"{indent}for c in range({self.width}):")
            inner += "    "
        self.lines += tr.render(tape, outs, inner, keep)
        self.lines += [inner + line for line in (tail or "").splitlines()]

    def scratch(self, n):
        """Offset in z of `n` new scratch entries (after the signals)."""
        at = self.sizes[2] + self.nwork
        self.nwork += int(n)
        return at

    def gather(self, dest, g0, n, gain=None, frm=0, indent=""):
        """Copy ``z[frm + I[g0 + q]]`` (times ``P[gain + q]``) to
        ``z[dest + q]``, q < n: a block's inputs gathered into scratch,
        without an allocation (a fancy index allocates); `indent` nests
        them in a block of the generated function."""
        at = f"{frm} + " if frm else ""
        for q in range(n):
            g = "" if gain is None else f" * P[{gain + q}]"
            self.move(f"z[{dest + q}", f"z[{at}I[{g0 + q}]", g, indent)

    def move(self, dest, frm, tail="", indent=""):
        """The statement ``dest] = frm]tail`` (`dest`, `frm`: an array and
        an index, the bracket left open; `frm` empty: ``dest] = tail``);
        in the batch, over the rows (one statement for every case: as
        one statement per case in the loops of the traced code it was
        measured slower, 0.53-0.61 against 0.47-0.51 µs a case for the
        AHV loop)."""
        self.emit(f"{indent}{dest}] = {frm}]{tail}" if frm else
                  f"{indent}{dest}] = {tail}")

    def declare(self, name, text):
        """A view or parameter record that calls may use: defined at the
        top of the function if :meth:`use` asks for it."""
        self.decls[name] = text

    def use(self, *names):
        self.used.update(names)
        return names[0] if len(names) == 1 else names

    def header(self):
        """The definitions of the used declarations; in the batch, first
        the flat views (``zf`` of ``z``, ...) that the traced code reads
        and writes case ``c``'s entries through, ``zf[k * W + c]`` with a
        literal offset and a loop of literal length W (the slice's
        width). Through them LLVM sees that the rows a loop touches are a
        fixed distance apart and vectorizes it over the cases: in the
        two-dimensional form (``z[k, c]``, the row length known at run time
        only) it proved the rows apart by run-time checks, one per pair,
        and gave up (AHV loop, 2026-12-21, 128 cases for 59.5 s in slices
        of 64, counted by ``perf stat``: 4.1e9 cycles and 7.2e9
        instructions, against 6.3e9 and 11.5e9 in the two-dimensional
        form)."""
        flat = [f"    {name} = {name[:-1]}.reshape({name[:-1]}.size)"
                for name in ("xf", "uf", "Pcf", "zf", "dxf")
                if name in self.used] if self.batch else []
        return flat + [f"    {name} = {text}" for name, text in
                       self.decls.items() if name in self.used]

    def c_wrapper(self):
        """Source of ``evaluate_c``: ``evaluate`` behind the C signature
        :data:`iictrl.backends.integrators.EVALUATE` (sizes fixed here;
        the caller's buffers are written in place), or for the batch
        source, ``evaluate_batch_c``
        (:data:`~iictrl.backends.integrators.EVALUATE_BATCH`)."""
        nx, nu, nz = self.sizes
        W = self.width
        return "\n".join([
            "", "",
            "def _evaluate_c(t, xp, up, Pp, Ip, want_dx, zp, dxp):",
            f"    ok = evaluate(t, carray(xp, {nx}), carray(up, {nu}),",
            f"                  carray(Pp, {self.np}), carray(Ip, "
            f"{self.ni}), want_dx != 0,",
            f"                  carray(zp, {nz + self.nwork}), "
            f"carray(dxp, {nx}))",
            "    return 1 if ok else 0", "", "",
            "def evaluate_c():",
            "    # compiled at the first integration (not at import: a",
            "    # system only evaluated does not pay for it)",
            "    global _C",
            "    if _C is None:",
            "        _C = _cfunc(EVALUATE, "
            "error_model=\"numpy\")(_evaluate_c)",
            "    return _C", "", "",
            "_C = None", ""]) if not self.batch else "\n".join([
            "", "",
            "def _evaluate_batch_c(t, B, xp, up, Pp, Pcp, Ip, want_dx, zp,",
            "                      dxp, okp):",
            f"    # B is {W}: rk4_lockstep passes this width, padded",
            f"    evaluate_batch(t, carray(xp, ({nx}, {W})), "
            f"carray(up, ({nu}, {W})),",
            f"                   carray(Pp, {self.np}), carray(Pcp, "
            f"({self.np}, {W})),",
            f"                   carray(Ip, {self.ni}), want_dx != 0,",
            f"                   carray(zp, ({nz + self.nwork}, {W})), "
            f"carray(dxp, ({nx}, {W})),",
            f"                   carray(okp, {W}))",
            "    return 1", "", "",
            "def evaluate_batch_c():",
            "    # compiled at the first lockstep batch",
            "    global _CB",
            "    if _CB is None:",
            "        _CB = _cfunc(EVALUATE_BATCH, "
            "error_model=\"numpy\")(_evaluate_batch_c)",
            "    return _CB", "", "",
            "_CB = None", ""])

    def params(self, values, fields, what):
        """Source of a kernel's parameter argument: the slice of P, or,
        for a kernel with named parameters (`fields`: ``((name, shape),
        ...)``), a namedtuple built from P: scalars, array views of P, or
        (fields ``(name, shape, 'tuple')``) nested tuples of floats, which
        cost nothing to build (an array view costs a reference count)."""
        p0, p1 = self.floats(values)
        if fields is None:
            return f"P[{p0}:{p1}]"
        alias = f"{self.prefix}p{len(self.records)}"
        self.records.append((alias, tuple(f[0] for f in fields)))
        # the batch reads named parameters per case: rows of Pc (nP, B)
        P = "Pc" if self.batch else "P"
        self.case_params.append((p0, p1))
        parts = []
        layout, at = _fields(fields, p0)
        for shape, start, kind in layout:
            end = start + int(np.prod(shape, dtype=int))
            if kind == "scalar":
                parts.append(f"{P}[{start}]")
            elif kind == "tuple":
                parts.append(_tuple_source(start, shape, P))
            elif self.batch:
                parts.append(f"Pc[{start}:{end}].reshape({shape + (-1,)})")
            else:
                parts.append(f"P[{start}:{end}].reshape({shape})")
        if at != p1:
            raise ValueError(f"{what}: the parameter fields describe "
                             f"{at - p0} values, the kernel has {p1 - p0}")
        return f"{alias}({', '.join(parts)})"

    def floats(self, values):
        a = np.asarray(values, dtype=float).ravel()
        start = self.np
        self.P.append(a)
        self.np += a.size
        return start, self.np

    def ints(self, values):
        a = np.asarray(values, dtype=np.int64).ravel()
        start = self.ni
        self.I.append(a)
        self.ni += a.size
        return start, self.ni

    def emit(self, line):
        self.lines.append("    " + line)

    def module(self):
        """The module's source: ``evaluate``, or for the batch source
        ``evaluate_batch``, with its C wrapper."""
        head = ["import collections", "", "import numpy as np",
                "from numba import carray", "",
                "from iictrl.backends.integrators import EVALUATE, "
                "EVALUATE_BATCH", "",
                "# the kernels, set in the module's namespace before it "
                "runs (digests: _fingerprint)"]
        for alias, fun in self.objects.items():
            py = getattr(fun, "py_func", fun)
            head.append(f"# {alias} = {py.__module__}."
                        f"{py.__qualname__} ({_fingerprint(fun)})")
        for alias, fields in self.records:
            head.append(f"{alias} = collections.namedtuple({alias!r}, "
                        f"{fields!r})")
        head += ["", "# _njit, _cfunc: numba's, cached in iictrl's private "
                 "folder (or not at all)",
                 "_jit = _njit(nogil=True, error_model=\"numpy\")", "",
                 "@_jit",
                 "def evaluate_batch(t, x, u, P, Pc, I, want_dx, z, dx, ok):"
                 if self.batch else
                 "def evaluate(t, x, u, P, I, want_dx, z, dx):"]
        return ("\n".join(head + self.header() + self.lines) + "\n"
                + self.c_wrapper())


def _kernels_of(blk, params):
    """Kernel description of one compiled block, or raise."""
    if blk.kind == "ss":
        n, m, ny = blk.A.shape[0], blk.B.shape[1], blk.C.shape[0]
        p = np.concatenate([[n, m, ny], blk.A.ravel(), blk.B.ravel(),
                            blk.C.ravel(), blk.D.ravel()])
        from . import kernels
        return "linear", (kernels.linear_update, kernels.linear_output, p,
                          None)
    law = find_law(blk.sys)
    if law is not None:
        return "ii", law
    factory = block_kernel(blk.sys)
    k = None if factory is None else factory(params)
    if k is None:          # none declared, or none for this configuration
        raise ValueError(
            f"backend='numba': block '{blk.name}' declares no numba kernel; "
            f"make it with iictrl.fast_nlsys (one definition for every "
            f"backend), or use backend='numpy'")
    return "block", (k.update, k.output, np.asarray(k.params, float),
                     k.fields)


def _takes_out(fun):
    """Whether a kernel takes the buffer for its result, ``out`` (the
    form every iictrl kernel has: the generated code then allocates
    nothing for it)."""
    try:
        return "out" in inspect.signature(_as_written(fun)).parameters
    except (TypeError, ValueError):
        return False


def _generate(cs):
    """Source and parameter vectors of the fused single-case function
    ``evaluate`` of a compiled system `cs`.

    Returns
    -------
    text, objects, P, I, src
        The module's source, its kernels by alias, the parameter vectors
        and the :class:`_Source` (its attribute ``case_params`` lists the
        ranges of P the batch reads per case).
    """
    src = _generate_source(cs)
    text = src.module()
    P = np.concatenate(src.P) if src.P else np.zeros(0)
    I = np.concatenate(src.I) if src.I else np.zeros(0, np.int64)
    return text, src.objects, P, I, src


def _generate_batch(cs, src, params, width=None):
    """Source and kernels of the module of ``evaluate_batch`` (the cases of
    a slice in lockstep, `width` of them: default
    :data:`LOCKSTEP_MAX_CASES`) of `cs`, whose single-case source is
    `src`, made with the block parameters `params` of `src` (a batch's own
    per-case values are set on `cs` while it runs): made at the first
    lockstep batch (a loop only simulated once, or run case by case, does
    not pay for it)."""
    width = LOCKSTEP_MAX_CASES if width is None else int(width)
    batch = _generate_source(cs, batch=True, params=params, width=width)
    if ((src.np, src.ni, src.nwork, src.case_params) !=
            (batch.np, batch.ni, batch.nwork, batch.case_params)):
        raise AssertionError("the batch source lays out P, I or the "
                             "scratch differently")    # a bug of this module
    return batch.module(), batch.objects


def _generate_source(cs, batch=False, params=None, width=None):
    """The :class:`_Source` of ``evaluate`` of a compiled system `cs`, or
    (`batch`) of ``evaluate_batch``, which takes the arrays of
    ``evaluate`` with the cases on a last axis, the parameters read per
    case as rows of ``Pc`` (nP, B), and clears ``ok[c]`` where case c
    trips a guard.

    ``evaluate(t, x, u, P, I, want_dx, z, dx)`` writes the signals into
    z[:nz] ([block outputs; external inputs; 0]) and the derivative into
    dx, and uses z[nz:] (``src.nwork`` entries) as scratch for the
    gathered block inputs, the regressors and the laws' intermediate
    values: a call allocates nothing when the kernels take ``out``.
    `params` are the blocks' parameters (default: those set on `cs`);
    `width` the number of cases of a batch's slice (its arrays' last
    axis, fixed in the batch source).
    """
    params = cs._params if params is None else params
    src = _Source(batch, width)
    src.sizes = (cs.nstates, cs.ninputs, cs._nz)
    from . import kernels
    fin = src.fn(kernels.all_finite, "guard")
    nz, nout = cs._nz, cs._nout
    # the signals start at 0 on every call, as a new vector would (a block
    # without feedthrough is evaluated before the blocks it reads)
    src.emit(f"z[:{nz}] = 0.0")
    src.emit(f"z[{nout}:{nout + cs.ninputs}] = u")
    src.emit("ok[:] = 1" if batch else "ok = True")
    position = {}
    for j, b in enumerate(cs.blocks):
        for o in range(b.osl.start, b.osl.stop):
            position[o] = j
    updates = []
    for j, b in enumerate(cs.blocks):
        if b.src is None:
            raise ValueError(
                f"backend='numba': the inputs of block '{b.name}' sum "
                f"several signals; the fused path supports one source per "
                f"input (use backend='numpy')")
        kind, data = _kernels_of(b, params.get(b.name))
        g0, g1 = src.ints(b.src)
        gain = None if b.gain1 is None else src.floats(b.gain1)[0]
        nin = g1 - g0
        w = src.scratch(nin)
        uvar = f"u{j}"
        src.emit(f"# block {j}: '{b.name}' ({kind})")
        src.gather(w, g0, nin, gain)
        src.declare(uvar, f"z[{w}:{w + nin}]")
        src.uoff[j] = w
        xs = f"x[{b.ssl.start}:{b.ssl.stop}]"
        os_ = f"z[{b.osl.start}:{b.osl.stop}]"
        if kind == "ii":
            law = data
            # every input of a feedthrough block comes from earlier blocks
            late = [q for q in b.src if q < nout and position[q] >= j]
            if late:
                raise ValueError(f"backend='numba': controller '{b.name}' "
                                 f"reads outputs of later blocks")
            _emit_controller(src, law, j, uvar, xs, os_, b)
            continue
        upd, out, p, fields = data
        pvar = f"p{j}"
        start = src.np
        parg = src.params(p, fields, f"block '{b.name}'")
        src.block_params[b.name] = (start, src.np, upd, out)
        src.declare(pvar, parg)
        sizes = (b.nstates, nin)
        # a linear block's leading sizes are structure: known when traced
        head = [float(v) for v in p[:3]] if kind == "linear" else None
        bargs = (b, w, nin, start, src.np, fields, head)
        # its inputs all known now (outputs of earlier blocks, or external):
        # output and update in one piece of code
        early = b.nstates and upd is not None and out is not None and all(
            q >= nout or position[q] < j for q in b.src)
        joined = False
        if out is None:
            for i in range(b.nstates):
                src.move(f"z[{b.osl.start + i}", f"x[{b.ssl.start + i}")
        else:
            f = src.fn(out, f"block '{b.name}' output")
            tape = src.tape()
            joined = early and _emit_joined(src, b, out, upd, tape,
                                            _block_args(src, tape, *bargs))
            if not joined and not _traced_kernel(
                    src, out, f"block '{b.name}' output", tape,
                    _block_args(src, tape, *bargs),
                    lambda i, o=b.osl.start: src.el("z", o + i), b.noutputs):
                src.emit(_kernel_call(f, out, f"t, {xs}, "
                                      f"{src.use(uvar)}, {src.use(pvar)}",
                                      os_))
            src.checks.append((f, f"block '{b.name}' output", sizes,
                               parg, b.noutputs))
        if b.nstates:
            if upd is None:
                raise ValueError(f"block '{b.name}' has states but its "
                                 f"kernel has no update function")
            f = src.fn(upd, f"block '{b.name}' update")
            if not joined:
                updates.append((j, b, f, upd, pvar, g0, nin, gain, w,
                                bargs))
            src.checks.append((f, f"block '{b.name}' update", sizes,
                               parg, b.nstates))
    src.emit("if want_dx:")
    for j, b, f, upd, pvar, g0, nin, gain, w, bargs in updates:
        # the inputs again: a block without feedthrough may read outputs
        # of blocks evaluated after it
        src.emit(f"    # block {j}: '{b.name}'")
        src.gather(w, g0, nin, gain, indent="    ")
        tape = src.tape()
        if _traced_kernel(src, upd, f"block '{b.name}' update", tape,
                          _block_args(src, tape, *bargs),
                          lambda i, a=b.ssl.start: src.el("dx", a + i),
                          b.nstates, indent="    "):
            continue
        src.emit("    " + _kernel_call(
            f, upd, f"t, x[{b.ssl.start}:{b.ssl.stop}], "
            f"{src.use(f'u{j}')}, {src.use(pvar)}",
            f"dx[{b.ssl.start}:{b.ssl.stop}]"))
    if batch:
        src.emit(f"    {fin}(dx, ok)")
        src.emit(f"{fin}(z[:{nz}], ok)")
        return src
    src.emit(f"    ok = ok and {fin}(dx)")
    src.emit(f"ok = ok and {fin}(z[:{nz}])")
    src.emit("return ok")
    return src


def _block_args(src, tape, b, w, nin, p0, p1, fields, head):
    """Traced arguments ``(t, x, u, p)`` of block `b`'s kernels: its
    states, its gathered inputs z[w:w + nin] and its parameters P[p0:p1]
    (`head`: the leading entries that are structure)."""
    return (tape.leaf("t"), src.leaves(tape, "x", range(b.ssl.start,
                                                       b.ssl.stop)),
            src.leaves(tape, "z", range(w, w + nin)),
            src.sym_params(tape, p0, p1, fields, head))


def _kernel_call(alias, fun, args, dest):
    """Source of a kernel call whose result goes to `dest` (a slice
    expression): passed as ``out`` when the kernel takes it, assigned
    otherwise."""
    if _takes_out(fun):
        return f"{alias}({args}, {dest})"
    return f"{dest} = {alias}({args})"


def _emit_controller(src, law, j, uvar, xs, os_, b):
    ns = len(law.steps)
    n1 = sum(st.p1 for st in law.steps)
    n2 = sum(st.p2 for st in law.steps)
    lay, p = law.layout()
    nw = ii_work_rows(np.asarray(lay))
    w = src.scratch(n1 + n2 + ns + nw)
    src.declare(f"phi1_{j}", f"z[{w}:{w + n1}]")
    src.declare(f"phi2_{j}", f"z[{w + n1}:{w + n1 + n2}]")
    src.declare(f"drift_{j}", f"z[{w + n1 + n2}:{w + n1 + n2 + ns}]")
    for i in range(ns):
        src.move(f"z[{w + n1 + n2 + i}", "", "0.0")
    work = f"z[{w + n1 + n2 + ns}:{w + n1 + n2 + ns + nw}]"
    win = src.uoff[j]
    o1 = o2 = 0
    for i, st in enumerate(law.steps):
        spec = st.spec
        for which, fun, size, off in (("phi1", spec.phi1, st.p1, o1),
                                      ("phi2", spec.phi2, st.p2, o2)):
            if size == 0:
                continue
            dest = f"{which}_{j}[{off}:{off + size}]"
            at = w + off + (n1 if which == "phi2" else 0)
            if fun is None:
                for e in range(size):
                    src.move(f"z[{at + e}", "", "1.0")
                continue
            line = _call_kernel(src, fun, law, st, which, win, dest, at)
            if line:
                src.use(f"{which}_{j}")
                src.emit(line)
            src.regressors.append(
                (regressor_kernel(fun), size,
                 f"controller '{law.name}', {st.label}: {which}"))
        if spec.drift is not None:
            call = _call_kernel(src, spec.drift, law, st, "drift", win,
                                None, w + n1 + n2 + i)
            if call:
                src.emit(f"{src.use(f'drift_{j}')}[{i}] = {call}")
        o1 += st.p1
        o2 += st.p2
    l0, l1 = src.ints(lay)
    p0, p1 = src.floats(p)
    if _emit_traced_law(src, j, b, lay, p0, p1, w, n1, n2, ns, nw):
        return
    law_fn = src.fn(ii_law, "controller")
    src.use(uvar, f"phi1_{j}", f"phi2_{j}", f"drift_{j}")
    src.emit(f"nbad{j} = {law_fn}(t, {xs}, {uvar}, P[{p0}:{p1}], "
             f"I[{l0}:{l1}], phi1_{j}, phi2_{j}, drift_{j}, z[0:0], "
             f"dx[{b.ssl.start}:{b.ssl.stop}], {os_}, {work})[2]")
    if src.batch:
        from . import kernels
        src.emit(f"{src.fn(kernels.clear_where, 'guard')}(ok, nbad{j})")
    else:
        src.emit(f"ok = ok and nbad{j} == 0")


def _emit_traced_law(src, j, b, lay, p0, p1, w, n1, n2, ns, nw):
    """Emit controller `j`'s law as straight-line code for its layout
    (:mod:`iictrl.backends.trace`); False (nothing emitted) where it
    cannot be traced."""
    from . import trace as tr
    tape = src.tape()
    a, o0, win = b.ssl.start, b.osl.start, src.uoff[j]
    el = src.el
    args = (tape.leaf("t"),
            src.leaves(tape, "x", range(a, b.ssl.stop)),
            src.leaves(tape, "z", range(win, win + len(b.src))),
            src.sym_params(tape, p0, p1, None),
            np.asarray(lay),
            src.leaves(tape, "z", range(w, w + n1)),
            src.leaves(tape, "z", range(w + n1, w + n1 + n2)),
            src.leaves(tape, "z", range(w + n1 + n2, w + n1 + n2 + ns)),
            tr.slots(0), tr.slots(b.nstates), tr.slots(b.noutputs),
            tr.slots(nw))
    try:
        _, (dx, y, nbad) = tr.trace(ii_law, args, tape)
    except tr.NotTraceable as exc:
        _log.debug("controller '%s': law called, not traced: %s", b.name,
                   exc)
        return False
    outs = ([(el("dx", a + i), v) for i, v in enumerate(dx)]
            + [(el("z", o0 + i), v) for i, v in enumerate(y)])
    bad = tr.source(nbad)
    src.emit_traced(tape, outs, (nbad,),
                    f"if {bad} != 0:\n    ok[c] = 0" if src.batch
                    else f"ok = ok and {bad} == 0")
    return True


def _traced_kernel(src, fun, tag, tape, args, dest, size, indent=""):
    """Emit the kernel call ``fun(*args)`` (`args`: leaves of `tape`,
    object arrays of them and concrete structure) as straight-line code
    storing its `size` values to ``dest(i)`` (`size` None: the kernel
    returns one value, stored to ``dest(0)``). False (nothing emitted)
    where it cannot be traced."""
    vals = _trace_values(fun, tag, tape, args, size)
    if vals is None:
        return False
    src.emit_traced(tape, [(dest(i), v) for i, v in enumerate(vals)], (),
                    None, indent)
    return True


def _trace_values(fun, tag, tape, args, size):
    """The traced values of ``fun(*args)`` on `tape` (as
    :func:`_traced_kernel` takes them), or None where it cannot be
    traced; nothing is emitted."""
    from . import trace as tr
    takes = size is not None and _takes_out(fun)
    out = (tr.slots(size),) if takes else ()
    try:
        _, res = tr.trace(fun, tuple(args) + out, tape)
        if size is None:
            if isinstance(res, np.ndarray):
                raise tr.NotTraceable("an array where a value was expected")
            vals = [res]
        else:
            vals = list(np.asarray(res, dtype=object).ravel())
            if len(vals) != size or not all(_traced_number(v) for v in
                                            vals):
                raise tr.NotTraceable(f"{len(vals)} values, {size} "
                                      f"expected")
    except tr.NotTraceable as exc:
        _log.debug("%s: kernel called, not traced: %s", tag, exc)
        return None
    return vals


#: The module of iictrl's own fixed kernels (linear blocks, the guard):
#: not called as written by _check_lengths (their helpers are numba
#: dispatchers, which Python would compile).
_OWN_KERNELS = __name__.rsplit(".", 1)[0] + ".kernels"


def _traced_number(v):
    """A traced value the generated code can store: a tape symbol or a
    real number (None, text or an array are not)."""
    from . import trace as tr
    return isinstance(v, tr.Sym) or (
        isinstance(v, (int, float, np.integer, np.floating))
        and not isinstance(v, bool))


def _emit_joined(src, b, out, upd, tape, args):
    """Emit block `b`'s output and update as one traced piece of code,
    where both trace: with ``want_dx`` its outputs and derivatives
    together (what they compute alike, such as a plant's forces, is
    computed once: the tape records each operation of the same operands
    once), else the outputs alone. Only for a block whose inputs are all
    known when its outputs are evaluated. False (nothing emitted) where
    either does not trace."""
    y = _trace_values(out, f"block '{b.name}' output", tape, args,
                      b.noutputs)
    d = None if y is None else _trace_values(
        upd, f"block '{b.name}' update", tape, args, b.nstates)
    if d is None:
        return False
    ys = [(src.el("z", b.osl.start + i), v) for i, v in enumerate(y)]
    ds = [(src.el("dx", b.ssl.start + i), v) for i, v in enumerate(d)]
    src.emit("if want_dx:")
    src.emit_traced(tape, ys + ds, (), None, "    ")
    src.emit("else:")
    src.emit_traced(tape, ys, (), None, "    ")
    return True


def _call_kernel(src, fun, law, st, which, win, dest, at):
    """Emit the call of a regressor (its result into `dest`, entries
    from z[at] on) or drift kernel (`dest` None: into z[at]); the signals
    it reads (inputs of the controller, from z[win] on) are gathered into
    scratch. Traced into straight-line code where it can be (returns
    None); else returns the call's source (for a drift, the value of the
    expression)."""
    rk = _regressor(fun, law, st, which)
    size = st.p1 if which == "phi1" else st.p2
    s0, s1 = src.ints([law.inputs.index(s) for s in rk.signals])
    label = f"controller '{law.name}', {st.label}: {which}"
    p0 = src.np
    parg = src.params(rk.params, rk.fields, label)
    f = src.fn(rk.function, label)
    src.checks.append((f, label, (len(rk.signals),), parg,
                       size if which != "drift" else None))
    w = src.scratch(s1 - s0)
    src.gather(w, s0, s1 - s0, frm=win)
    tape = src.tape()
    if _traced_kernel(src, rk.function, label, tape, (
            src.leaves(tape, "z", range(w, s1 - s0 + w)),
            src.sym_params(tape, p0, src.np, rk.fields)),
            lambda i: src.el("z", at + i), None if dest is None else size):
        return None
    args = f"z[{w}:{w + s1 - s0}], {parg}"
    if dest is None:
        return f"{f}({args})"
    return _kernel_call(f, rk.function, args, dest)


def _regressor(fun, law, st, which):
    rk = regressor_kernel(fun)
    if rk is None:
        raise ValueError(
            f"backend='numba': controller '{law.name}', {st.label}: the "
            f"{which} callable {getattr(fun, '__qualname__', fun)!r} "
            f"declares no numba kernel; make it with iictrl.regressor, or "
            f"use backend='numpy'")
    missing = [s for s in rk.signals if s not in law.inputs]
    if missing:
        raise ValueError(f"controller '{law.name}', {st.label}: the {which} "
                         f"kernel reads {missing}, which are not inputs of "
                         f"the controller")
    return rk


def _load(text, objects=None):
    """The module of a generated source `text`, with the kernels it calls
    (`objects`, ``{alias: dispatcher}``) in its namespace.

    What runs is always `text` itself, compiled from memory: a file in the
    cache is never imported. With a private cache folder the text is also
    written there (rewritten, and numba's files of it removed, when the
    file on disk differs), because numba keys its on-disk cache by the
    source file; without one (:func:`cache_dir` is None) numba compiles
    in memory and nothing is read from disk.
    """
    digest = hashlib.sha256(text.encode()).hexdigest()[:32]
    name = f"iictrl_fused_{digest}"
    if name in _sys.modules:
        return _sys.modules[name]
    folder = cache_dir()
    if folder is None:
        path, cached = f"<{name}>", False
    else:
        path, cached = os.path.join(folder, name + ".py"), True
        try:
            with open(path, encoding="utf-8") as fh:
                on_disk = fh.read(len(text) + 1)
        except (OSError, UnicodeDecodeError):
            on_disk = None
        if on_disk != text:
            # missing, or not the text its name is the hash of: numba's
            # compiled files of it cannot be trusted either
            numba_dir = _cache.numba_cache_path(path, folder)
            for stale in glob.glob(os.path.join(numba_dir,
                                                glob.escape(name) + ".*")):
                os.unlink(stale)
            _cache.write_private(path, text)
    mod = types.ModuleType(name)
    mod.__file__ = path
    mod._CACHE = cached
    root = folder if cached else None
    mod._njit = functools.partial(_cache.njit, root)
    mod._cfunc = functools.partial(_cache.cfunc, root)
    mod.__dict__.update(objects or {})
    _sys.modules[name] = mod
    try:
        exec(compile(text, path, "exec"), mod.__dict__)
    except BaseException:
        del _sys.modules[name]
        raise
    return mod


def _same_kernel(a, b):
    if a is None or b is None:
        return a is b
    return _resolve_quiet(a) is _resolve_quiet(b)


def _resolve_quiet(ref):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        return _resolve(ref, "kernel")


def _numba_reason(exc):
    """The informative part of a numba typing error: the function that
    failed (the innermost one named) and the first line that says why."""
    import re
    text = str(exc)
    why = next((ln.strip() for ln in text.splitlines() if ln.strip()
                and not ln.strip().startswith(("Failed in", "During:",
                                               "File ", "<source", "^"))),
               type(exc).__name__)
    names = re.findall(r"CPUDispatcher\(<function (\S+) at", text)
    inner = [n for n in names if n not in ("evaluate_batch", "evaluate")]
    return f"in {inner[0]}: {why}" if inner else why


def _is_numba_error(exc):
    from numba.core.errors import NumbaError
    return isinstance(exc, NumbaError)


def _need_numba():
    if not numba_available():
        raise ImportError("backend='numba' needs numba: pip install "
                          "'iictrl[fast]' (or use backend='numpy')")


class FusedSystem(CompiledSystem):
    """A :class:`~iictrl.backends.compiled.CompiledSystem` whose single-case
    right-hand side and outputs run in one numba function (module doc).

    Every attribute of the compiled system is unchanged. Its batches
    (:func:`~iictrl.backends.compiled.simulate_batch`) run in compiled
    code too: each case alone, or the cases of a thread in lockstep
    through ``evaluate_batch``, generated at the first lockstep batch in
    a module of its own (the same walk over the blocks with a last axis
    over cases on every array).

    Parameters
    ----------
    sys : InterconnectedSystem
    ahead_of_time : bool, optional
        Single runs and evaluations through an ahead-of-time compiled
        extension module (:mod:`iictrl.backends.aot`): built at the first
        use of a structure (about 40 s for the AHV loop), then
        imported from the cache without numba's compiler start-up.
        Default False.

    Attributes
    ----------
    source_path : str or None
        The generated module's file in :func:`cache_dir` (None when the
        run is uncached; the module always runs from memory).
    ahead_of_time : bool
        Whether single runs use the ahead-of-time module.

    Raises
    ------
    ImportError
        Without numba (install ``iictrl[fast]``).
    ValueError
        If a block or regressor declares no kernel (naming it), or the
        wiring sums signals.
    RuntimeError
        With `ahead_of_time`, if the extension module cannot be built (no
        C compiler, say).
    """

    def __init__(self, sys, ahead_of_time=False):
        _need_numba()
        super().__init__(sys)
        self.ahead_of_time = bool(ahead_of_time)
        self._aot = None
        self._build()

    def _build(self):
        text, objects, P, I, src = _generate(self)
        self._module = _load(text, objects)
        self._block_params = src.block_params
        self._case_params = src.case_params
        # what the lockstep module is generated from, when first needed
        self._src = src
        self._src_params = {k: dict(v) for k, v in self._params.items()}
        # the lockstep functions made so far, by slice width
        self._lockstep = {}
        self._lockstep_error = None
        self.source_path = (self._module.__file__ if self._module._CACHE
                            else None)
        self._P, self._I = P, I
        self._nbuf = self._nz + src.nwork      # signals, then scratch
        self._evaluate = self._module.evaluate
        self._check_lengths(src)
        if self.ahead_of_time:
            from . import aot as _aot
            # an ahead-of-time module built before needs no compiler
            self._aot = _aot.cached(text, self._nbuf)
            if self._aot is None:
                self._warm_up(src)
                self._aot = _aot.build(text, self._nbuf, self._module)
            self._evaluate = self._aot.evaluate
        else:
            self._warm_up(src)
        # the block inputs (python-control's ulist, in the subsystems'
        # order) as a gather from the signals, for the system outputs
        self._ulist_src, self._ulist_gain = self._walk.input_gather()

    def _check_lengths(self, src):
        """Each regressor or drift kernel returns as many values as its
        step has parameters, and each block kernel as many as the block
        has outputs or states (called as written, in Python, before numba
        compiles anything: a kernel returning None, text or another count
        is named here rather than in numba's typing message)."""
        from .._validate import kernel_values
        for alias, what, sizes, parg, size in src.checks:
            own = getattr(_as_written(src.objects[alias]), "__module__",
                          "") == _OWN_KERNELS
            if len(sizes) == 2 and not own:  # a block's f(t, x, u, p)
                # (a kernel with `out` returns a new array without it;
                # one that cannot run as Python is left to numba)
                try:
                    val = self._call_kernel(
                        alias, what, parg, 0.0, np.ones(sizes[0]),
                        np.ones(sizes[1]), fun=_as_written(
                            src.objects[alias]))
                except Exception:      # noqa: BLE001 (judged by numba)
                    continue
                kernel_values(val, size, f"{what} kernel")
            if len(sizes) == 1:             # a regressor or drift: f(s, p)
                # its length, from the function as written (compiling each
                # kernel alone would cost seconds per build; _warm_up
                # compiles the generated function as a whole)
                val = self._call_kernel(alias, what, parg,
                                        np.ones(sizes[0]),
                                        fun=_as_written(src.objects[alias]))
                got = np.size(val)
                if size is not None and got != size:
                    raise ValueError(f"{what}: the kernel returns {got} "
                                     f"values, the step has {size} "
                                     f"parameters")

    def _warm_up(self, src):
        """Compile (or load from numba's cache) the generated function,
        naming a kernel numba cannot compile."""
        # compile (or load from the cache) now, for the one signature used:
        # contiguous float64 vectors (the wrappers below make sure of it)
        try:
            with np.errstate(all="ignore"):
                self._call(0.0, np.ones(self.nstates),
                           np.ones(self.ninputs), True)
        except Exception as exc:
            if not _is_numba_error(exc):
                raise
            # name the kernel numba cannot compile
            for alias, what, sizes, parg, size in src.checks:
                args = (np.ones(sizes[0]),) if len(sizes) == 1 else (
                    0.0, np.ones(sizes[0]), np.ones(sizes[1]))
                self._call_kernel(alias, what, parg, *args)
            raise

    def _call_kernel(self, alias, what, parg, *args, fun=None):
        """Call one kernel of the generated module (or `fun`, the same
        function as written) with sample arguments (its parameters as
        `evaluate` builds them); a kernel numba cannot compile raises
        ValueError naming it."""
        ns = self._module.__dict__
        fun = ns[alias] if fun is None else fun
        p = eval(parg, ns, {"P": self._P})           # noqa: S307 (own source)
        try:
            with np.errstate(all="ignore"):
                return fun(*args, p)
        except Exception as exc:
            if not _is_numba_error(exc):
                raise
            py = getattr(fun, "py_func", fun)
            first = str(exc).strip().splitlines()
            raise ValueError(
                f"backend='numba': {what}: numba cannot compile "
                f"{py.__module__}.{py.__qualname__}: "
                f"{first[0] if first else type(exc).__name__} (write it "
                f"with the numpy subset numba supports, or use "
                f"backend='numpy')") from exc

    def _run_rk45(self, T, Uarr, X, hold, rtol, atol, max_step, x0=None,
                  warm_up=False):
        # (the integrator is compiled, or loaded from the cache, at the
        # first call: a system only evaluated, never integrated, does not
        # pay for it)
        """Integrate in compiled code (:mod:`iictrl.backends.integrators`):
        what :func:`iictrl.simulate` does for ``method='RK45'``.

        Parameters
        ----------
        T : ndarray (nt,)
            Output times [s].
        Uarr : ndarray (ninputs, nt)
            Inputs at T.
        X : ndarray (nstates, nt)
            Column 0 is the initial state (or `x0`); filled column by
            column, NaN left after a failure.
        hold : {'linear', 'zoh'}
        rtol, atol, max_step : float

        Returns
        -------
        stats : dict
            ``nfev``, ``accepted``, ``rejected``.

        Raises
        ------
        SimulationError
            The error :func:`iictrl.simulate` raises on scipy's stepping,
            named by replaying the failing evaluation on the numpy path.
        """
        from . import integrators as _integrators
        n = self.nstates
        x0 = np.ascontiguousarray(X[:, 0] if x0 is None else x0, float)
        Xr = np.full((len(T), n), np.nan)
        trip = np.full(1 + n + self.ninputs, np.nan)
        stats = np.zeros(len(_integrators.STATS), np.int64)
        args = (np.ascontiguousarray(T, float), np.ascontiguousarray(
            Uarr.T, float), hold == "linear", x0, float(rtol), float(atol),
            float(max_step), self._P, self._I, Xr, trip, stats)
        if self._aot is not None:
            code, t = self._aot.run(*args)
        else:
            code, t = _integrators.rk45_run(self._module.evaluate_c(),
                                            self._nbuf, *args)
        X[:, :] = Xr.T
        info = dict(zip(_integrators.STATS, stats.tolist()))
        if warm_up or code == _integrators.FINISHED:
            return info
        if code == _integrators.TRIPPED:
            raise self._replayed_error(trip, CompiledSystem._rhs,
                                       f"simulation of '{self.name}'")
        if code == _integrators.NONFINITE_STATE:
            raise NonFiniteSignalError(
                f"simulation of '{self.name}': the state is not finite at "
                f"t = {t:.6g} s", t=float(t), block=self.name)
        raise SimulationError(
            f"simulation of '{self.name}': the solver failed at t = "
            f"{t:.6g} s: the step size fell below the spacing of "
            f"floating-point numbers", t=float(t), block=self.name)

    def _simulate_batch(self, T, Uarr, X, N, msub, record_states,
                        batch_params, rows, threads=None, lockstep=None,
                        report=None):
        """:func:`~iictrl.backends.compiled.simulate_batch` in compiled code:
        the fixed-step RK4 of :func:`iictrl.backends.integrators.rk4_batch`
        (each case alone) or
        :func:`~iictrl.backends.integrators.rk4_lockstep` (the cases of a
        slice together; `lockstep` as simulate_batch documents it),
        slices of the cases on `threads` threads (default one per CPU),
        with the numpy path's stages, hold and failure rules; `msub` the
        RK4 steps of each output interval (``iictrl._limits.rk4_steps``).

        Returns
        -------
        Xs, Ys, status, errors, failed_at
            As :class:`~iictrl.backends.compiled.BatchResult` holds them.
        """
        from . import integrators as _integrators
        from .core import _slice_param
        nt, n, m = len(T), self.nstates, self.ninputs
        Pm = self._case_vectors(batch_params, N)
        og = (np.asarray(self._ogather, np.int64)[rows]
              if self._ogather is not None else np.zeros(0, np.int64))
        Om = np.ascontiguousarray(self._omap[rows] if og.size == 0
                                  else np.zeros((0, 0)))
        Uarr = np.broadcast_to(Uarr, (N, m, nt))
        # (cases, time, inputs); one case's row when every case has it
        U = np.ascontiguousarray(
            (Uarr[:1] if Uarr.strides[0] == 0 else Uarr).transpose(0, 2, 1))
        X0 = np.ascontiguousarray(X.T)
        Y = np.full((N, len(rows), nt), np.nan)
        Xs = np.full((N, n, nt) if record_states else (N, 0, 0), np.nan)
        code = np.zeros(N, np.int64)
        t_fail = np.full(N, np.nan)
        trip = np.full((N, 1 + n + m), np.nan)
        args = (np.ascontiguousarray(T, float), U, X0, Pm, self._I, msub,
                self._nout, np.asarray(self._ulist_src, np.int64),
                np.asarray(self._ulist_gain, float), og, Om, Y, Xs,
                bool(record_states), code, t_fail, trip)
        nthreads = max(1, min(N, threads if threads is not None
                              else (os.cpu_count() or 1)))
        if lockstep is None and N / nthreads < LOCKSTEP_MIN_CASES:
            lockstep = False        # too few cases a thread to pay off
        # in lockstep, slices of at most LOCKSTEP_MAX_CASES cases, taken
        # in turn by the threads, through the function of their width
        together_slices = max(nthreads, -(-N // LOCKSTEP_MAX_CASES))
        width = _slice_width(-(-N // together_slices))
        why = None if lockstep is False else self._lockstep_refusal(Pm,
                                                                    width)
        if lockstep and why:
            raise ValueError(f"simulate_batch(lockstep=True): {why}")
        if lockstep is None and why:
            _log.info("simulate_batch: '%s' runs case by case: %s",
                      self.name, why)
        together = not (lockstep is False or why)
        if not together:
            run = functools.partial(_integrators.rk4_batch,
                                    self._module.evaluate_c(), self._nbuf)
        else:
            run = functools.partial(_integrators.rk4_lockstep,
                                    self._lockstep[width], self._nbuf,
                                    width)
            args = args[:4] + (np.ascontiguousarray(Pm[0]),) + args[4:]
        # one slice per thread, or the lockstep slices
        nslices = together_slices if together else nthreads
        bounds = np.linspace(0, N, nslices + 1).round().astype(int)
        with np.errstate(all="ignore"):
            done = 0
            if nthreads == 1:
                for a, b in zip(bounds[:-1], bounds[1:]):
                    run(int(a), int(b), *args)
                    done += int(b - a)
                    if report is not None:
                        report.update(done)
            else:
                # the compiled function releases the GIL
                with cf.ThreadPoolExecutor(nthreads) as pool:
                    jobs = {pool.submit(run, int(a), int(b), *args):
                            int(b - a)
                            for a, b in zip(bounds[:-1], bounds[1:])}
                    for job in cf.as_completed(jobs):
                        job.result()
                        done += jobs[job]
                        if report is not None:
                            report.update(done)
        status = ["ok" if k == _integrators.FINISHED else "failed"
                  for k in code]
        errors = [None] * N
        failed_at = np.where(code == _integrators.FINISHED, np.nan, t_fail)
        saved = self._params
        try:
            for c in np.flatnonzero(code != _integrators.FINISHED):
                self._params = {b: {k: _slice_param(v, int(c), N)
                                    for k, v in vals.items()}
                                for b, vals in batch_params.items()}
                errors[c] = self._case_error(int(code[c]), trip[c], int(c))
        finally:
            self._params = saved
        if not record_states:
            Xs = np.full((N, n, 1), np.nan)
        return Xs, Y, status, errors, failed_at

    def _lockstep_refusal(self, Pm, width=None):
        """Why the cases of a batch with parameter vectors `Pm` cannot run
        in lockstep, or None (the lockstep function for slices of `width`
        cases, default :data:`LOCKSTEP_MAX_CASES`, compiled now, or loaded
        from the cache, at its first use)."""
        width = LOCKSTEP_MAX_CASES if width is None else int(width)
        varying = np.flatnonzero(np.any(Pm != Pm[:1], axis=0))
        per_case = np.zeros(Pm.shape[1], bool)
        for p0, p1 in self._case_params:
            per_case[p0:p1] = True
        shared = varying[~per_case[varying]]
        if shared.size:
            names = [name for name, (p0, p1, *_) in
                     self._block_params.items()
                     if ((shared >= p0) & (shared < p1)).any()]
            return (f"parameters of block(s) {names or ['(wiring)']} "
                    f"differ between cases, and the lockstep form reads "
                    f"them as shared (only the named parameters of a "
                    f"block's kernel may differ per case)")
        if width not in self._lockstep and self._lockstep_error is None:
            try:
                with np.errstate(all="ignore"):
                    text, objects = _generate_batch(self, self._src,
                                                    self._src_params, width)
                    self._lockstep[width] = _load(
                        text, objects).evaluate_batch_c()
            except Exception as exc:
                if not _is_numba_error(exc):
                    raise
                self._lockstep_error = (
                    f"its kernels do not compile for rows over cases "
                    f"({_numba_reason(exc)}); write them elementwise, "
                    f"with the result made by 'if out is None:' (module "
                    f"iictrl.fastsys)")
        return self._lockstep_error

    def _case_vectors(self, batch_params, N):
        """The parameter vector of ``evaluate`` for each case, (N, nP):
        the kernels' parameters of the blocks with per-case values
        recomputed case by case."""
        from .core import _slice_param
        Pm = np.repeat(self._P[None, :], N, axis=0)
        blocks = {b.name: b for b in self.blocks}
        for name, vals in batch_params.items():
            per = [k for k, v in vals.items()
                   if _slice_param(v, 0, N) is not v]
            where = self._block_params.get(name)
            if where is None:
                if per:
                    raise ValueError(
                        f"simulate_batch, backend='numba': block '{name}' "
                        f"has per-case values of {per}, which its compiled "
                        f"form does not take per case; use "
                        f"backend='numpy'")
                continue
            p0, p1, upd, out = where
            factory = block_kernel(blocks[name].sys)
            for c in (range(N) if per else [slice(None)]):
                k = factory({key: _slice_param(v, c, N) if per else v
                             for key, v in vals.items()})
                which = f"case {c} of block" if per else "block"
                vec = None if k is None else np.asarray(k.params,
                                                        float).ravel()
                if vec is None or not all(
                        _same_kernel(a, b) for a, b in
                        ((k.update, upd), (k.output, out))):
                    raise ValueError(
                        f"simulate_batch, backend='numba': {which} "
                        f"'{name}' changes the block's kernels (e.g. a "
                        f"scheduled fault); use backend='numpy'")
                if vec.size != p1 - p0:
                    raise ValueError(
                        f"simulate_batch, backend='numba': {which} "
                        f"'{name}' has {vec.size} kernel parameters, its "
                        f"compiled form {p1 - p0}: give per-case values as "
                        f"arrays of shape (N,) + the parameter's shape")
                Pm[c, p0:p1] = vec          # one case, or all (shared)
        return np.ascontiguousarray(Pm)

    def _case_error(self, code, trip, c):
        """The named error of a failed case of :meth:`_simulate_batch`."""
        from . import integrators as _integrators
        n = self.nstates
        if code == _integrators.NONFINITE_STATE:
            t, x = float(trip[0]), trip[1:1 + n]
            j = int(np.flatnonzero(~np.isfinite(x))[0])
            blk, st = self.signal_owner(j)
            return NonFiniteSignalError(
                f"simulate_batch: state '{st}' of block '{blk}' is not "
                f"finite at t = {t:.6g} s (case {c})", t=t, block=blk,
                signal=st)
        replay = CompiledSystem._out if code == \
            _integrators.OUTPUT_TRIPPED else CompiledSystem._rhs
        return self._replayed_error(trip, replay, "simulate_batch",
                                    f" (case {c})")

    def _replayed_error(self, trip, replay, where, case=""):
        """The named error of a guard trip ``[t, x, u]`` of a compiled
        run: its evaluation replayed on the numpy path (`replay`,
        ``CompiledSystem._rhs`` or ``._out``), which raises the block's
        own error; `where` and `case` name the run in the messages."""
        from .core import _CASE_ERRORS
        n = self.nstates
        t, x, u = float(trip[0]), trip[1:1 + n], trip[1 + n:]
        try:
            with np.errstate(all="ignore"):
                val = replay(self, t, x, u)
        except _CASE_ERRORS as exc:
            return exc
        bad = np.flatnonzero(~np.isfinite(val))
        if bad.size and replay is CompiledSystem._rhs:
            label = self.state_labels[int(bad[0])]
            return NonFiniteSignalError(
                f"{where}: derivative of state '{label}' is not finite at "
                f"t = {t:.6g} s{case}", t=t, block=self.name, signal=label)
        # the numpy path evaluates it (the two differ by rounding only)
        return SimulationError(
            f"{where}: a guard of the compiled right-hand side tripped at "
            f"t = {t:.6g} s{case}, which the numpy path, replaying it, does "
            f"not reproduce (a value at the guard's limit); run "
            f"backend='numpy' to see it", t=t, block=self.name)

    def set_params(self, params=None):
        CompiledSystem.set_params(self, params)
        if getattr(self, "_module", None) is not None:
            self._build()

    def _call(self, t, x, u, want_dx):
        """``(z, dx, ok)`` of the generated function at (t, x, u): z the
        signals [block outputs; external inputs; 0] (scratch dropped)."""
        z = np.empty(self._nbuf)
        dx = np.empty(self.nstates)
        ok = self._evaluate(float(t), np.ascontiguousarray(x, float),
                            np.ascontiguousarray(u, float), self._P,
                            self._I, want_dx, z, dx)
        return z[:self._nz], dx, ok

    def _rhs(self, t, x, u):
        if np.ndim(x) != 1:                 # a batch: the numpy path
            return CompiledSystem._rhs(self, t, x, u)
        z, dx, ok = self._call(t, x, u, True)
        if not ok:
            return CompiledSystem._rhs(self, t, x, u)   # raises, named
        return dx

    def _out(self, t, x, u):
        if np.ndim(x) != 1:
            return CompiledSystem._out(self, t, x, u)
        z, _, ok = self._call(t, x, u, False)
        if not ok:
            return CompiledSystem._out(self, t, x, u)
        full = np.concatenate([z[:self._nout], z[self._ulist_src]
                               * self._ulist_gain])
        return self._omap @ full

    def signals(self, t, x, u):
        """Every block output at (t, x, u), as the vector the generated
        function uses: [block outputs; external inputs; 0]."""
        z, _, ok = self._call(t, x, u, False)
        if not ok:
            CompiledSystem._rhs(self, t, np.asarray(x, float),
                                np.asarray(u, float))
            raise NonFiniteSignalError(
                f"'{self.name}': a signal is not finite at t = {t:.6g} s",
                t=float(t), block=self.name)
        return z
