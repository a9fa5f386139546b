"""Straight-line code of an elementwise kernel, recorded by running it.

The block equations are written once, elementwise over cases
(:mod:`iictrl.backends.elementwise`). Compiled as they are, a kernel
reads its structure (a controller's layout: steps, estimated entries,
which modification) from integer arrays at run time, and over the rows
of a lockstep batch every statement is a loop with a temporary row of
its own. :func:`trace` runs the same function once in Python, with
symbolic values for its floats and the structure's integers as they
are, and records every floating-point operation it performs, in order:
the result is the kernel as straight-line code for that structure, with
every number still read at run time (so the text depends on the
structure only, and numba's cache keeps serving it). The numba backend
writes it into its generated right-hand side: once for a single case,
and inside a loop over the cases of a lockstep batch (one case's values
at a time, no temporary rows).

The recorded code performs the kernel's operations, with the same
operands in the same order and the same numpy functions, so it computes
the same bits as the kernel compiled as it is. Tracing fails
(:class:`NotTraceable`) where the kernel's course depends on a value (a branch,
``int()`` or an index taken from a float): the caller then calls the
kernel as before. Internal.
"""

import math
import operator
import types

import numpy as np

__all__ = []          # internal


class NotTraceable(Exception):
    """The kernel's course depends on a value known only at run time."""


def _lit(v):
    """Source of a concrete value (a Python or numpy scalar)."""
    if isinstance(v, (bool, np.bool_)):
        return "True" if v else "False"
    if isinstance(v, (int, np.integer)):
        return repr(int(v))
    if isinstance(v, (float, np.floating)):
        f = float(v)
        if math.isnan(f):
            return "np.nan"
        if math.isinf(f):
            return "np.inf" if f > 0 else "(-np.inf)"
        # a Python float literal: float64 in numba, as the kernel's own
        # constants and the values it computed from them are
        return repr(f)
    raise NotTraceable(f"a value of type {type(v).__name__} in arithmetic")


class Tape:
    """The recorded statements: ``(name, expression, operands)`` in order;
    leaves are statements that read an argument (their source).

    A statement whose expression was recorded before (the same function
    or operator of the same operands) is that earlier value: every
    recorded operation is pure, so it would compute the same bits. A
    kernel that repeats a computation, and two kernels traced on one tape
    (a block's output and update), compute it once.
    """

    def __init__(self, prefix="v"):
        self.prefix = prefix
        self.lines = []
        self._seen = {}         # expression (a leaf: its source) -> Sym

    def new(self, expr, deps):
        sym = self._seen.get(expr)
        if sym is None:
            name = f"{self.prefix}{len(self.lines)}"
            self.lines.append((name, expr, deps))
            sym = self._seen[expr] = Sym(self, name)
        return sym

    def leaf(self, text):
        """The value read by the source `text` (one statement per text,
        as for every expression)."""
        return self.new(text, ())


def _src(v):
    return v.name if isinstance(v, Sym) else _lit(v)


def _deps(*vals):
    return tuple(v.name for v in vals if isinstance(v, Sym))


def _binary(op, sym):
    def f(a, b):
        if not isinstance(b, (Sym, int, float, bool, np.number, np.bool_)):
            return NotImplemented
        return a.tape.new(f"{_src(a)} {sym} {_src(b)}", _deps(a, b))

    def r(a, b):
        if not isinstance(b, (int, float, bool, np.number, np.bool_)):
            return NotImplemented
        return a.tape.new(f"{_src(b)} {sym} {_src(a)}", _deps(a, b))
    return f, r


class Sym:
    """A scalar the kernel computes at run time: the name of the recorded
    statement that holds it."""

    __slots__ = ("tape", "name")
    # numpy scalars and ufuncs defer to the Python operators below
    __array_ufunc__ = None

    def __init__(self, tape, name):
        self.tape, self.name = tape, name

    __add__, __radd__ = _binary(operator.add, "+")
    __sub__, __rsub__ = _binary(operator.sub, "-")
    __mul__, __rmul__ = _binary(operator.mul, "*")
    __truediv__, __rtruediv__ = _binary(operator.truediv, "/")
    __floordiv__, __rfloordiv__ = _binary(operator.floordiv, "//")
    __mod__, __rmod__ = _binary(operator.mod, "%")
    __pow__, __rpow__ = _binary(operator.pow, "**")
    __and__, __rand__ = _binary(operator.and_, "&")
    __or__, __ror__ = _binary(operator.or_, "|")
    __lt__, __gt__ = _binary(operator.lt, "<")[0], _binary(operator.gt,
                                                            ">")[0]
    __le__, __ge__ = _binary(operator.le, "<=")[0], _binary(operator.ge,
                                                             ">=")[0]
    __eq__, __ne__ = _binary(operator.eq, "==")[0], _binary(operator.ne,
                                                            "!=")[0]
    __hash__ = object.__hash__

    def __neg__(self):
        return self.tape.new(f"-{self.name}", (self.name,))

    def __pos__(self):
        return self

    def __abs__(self):
        return self.tape.new(f"np.abs({self.name})", (self.name,))

    def __invert__(self):
        return self.tape.new(f"~{self.name}", (self.name,))

    def __bool__(self):
        raise NotTraceable("a branch on a value known only at run time")

    def __index__(self):
        raise NotTraceable("an index or size taken from a run-time value")

    __int__ = __float__ = __index__


def _scalar_fn(name, nargs):
    """numpy's `name` on scalars: recorded for a Sym operand, computed for
    concrete ones."""
    real = getattr(np, name)

    def f(*args):
        if not any(isinstance(a, Sym) for a in args):
            return real(*args)
        tape = next(a for a in args if isinstance(a, Sym)).tape
        return tape.new(f"np.{name}({', '.join(_src(a) for a in args)})",
                        _deps(*args))
    return f


def _refuse(*args, **kwargs):
    raise NotTraceable("a product or reduction over arrays (np.dot, @, "
                       "np.sum, ...): numba's order of its sums differs "
                       "from the one recorded")


class _Values(np.ndarray):
    """An object array of traced values: numpy's, with the matrix product
    refused (numba computes it with BLAS, in another order)."""

    __matmul__ = __rmatmul__ = __imatmul__ = _refuse
    dot = sum = prod = cumsum = cumprod = mean = _refuse


def slots(n):
    """An object array of `n` empty slots (a kernel's ``out``)."""
    return np.full(n, None, dtype=object).view(_Values)


#: numpy functions that reduce or multiply arrays: refused (see _refuse).
_REDUCTIONS = ("sum", "dot", "matmul", "prod", "cumsum", "cumprod", "mean",
               "einsum", "inner", "outer", "tensordot", "vdot", "linalg",
               "trace", "nansum", "average", "std", "var", "convolve",
               "polyval", "interp")

#: numpy's elementwise functions a kernel may call on traced values.
_UFUNCS = {"abs": 1, "absolute": 1, "sin": 1, "cos": 1, "tan": 1, "exp": 1,
           "log": 1, "sqrt": 1, "arcsin": 1, "arccos": 1, "arctan": 1,
           "tanh": 1, "sinh": 1, "cosh": 1, "sign": 1, "square": 1,
           "deg2rad": 1, "rad2deg": 1, "minimum": 2, "maximum": 2,
           "arctan2": 2, "hypot": 2, "power": 2, "fmin": 2, "fmax": 2}


class _Numpy(types.ModuleType):
    """The ``np`` a traced kernel sees: numpy, with its elementwise
    functions recording on traced values (scalars, or object arrays of
    them) and new arrays made of objects (so that they hold traced
    values)."""

    def __init__(self):
        super().__init__("numpy")
        for name, nargs in _UFUNCS.items():
            scalar = _scalar_fn(name, nargs)
            setattr(self, name, self._elementwise(scalar, nargs))
        for name in _REDUCTIONS:
            setattr(self, name, _refuse)

    @staticmethod
    def _elementwise(scalar, nargs):
        over = np.frompyfunc(scalar, nargs, 1)

        def f(*args):
            if any(isinstance(a, np.ndarray) for a in args):
                return over(*args)
            return scalar(*args)
        return f

    @staticmethod
    def empty(shape, dtype=None):
        return np.full(shape, None, dtype=object).view(_Values)

    @staticmethod
    def zeros(shape, dtype=None):
        return np.full(shape, 0.0, dtype=object).view(_Values)

    @staticmethod
    def ones(shape, dtype=None):
        return np.full(shape, 1.0, dtype=object).view(_Values)

    @staticmethod
    def where(cond, a, b):
        raise NotTraceable("np.where (its numba typing differs for floats)")

    def __getattr__(self, name):
        return getattr(np, name)


_NP = _Numpy()


def _traced_copy(fun, done):
    """`fun` with ``np`` and the plain functions it calls replaced by
    their recording versions."""
    if fun in done:
        return done[fun]
    py = getattr(fun, "py_func", fun)
    py = getattr(py, "__wrapped__", py)
    if not isinstance(py, types.FunctionType):
        raise NotTraceable(f"{py!r} is not a Python function")
    glb = py.__globals__
    subs = {"np": _NP} if glb.get("np") is np else {}
    copy = types.FunctionType(py.__code__, glb, py.__name__, py.__defaults__,
                              py.__closure__)
    done[fun] = copy
    for name in _names(py.__code__):
        val = glb.get(name)
        if val is np or name == "np":
            continue
        if isinstance(val, types.ModuleType):
            if val.__name__ in ("math", "numba"):
                raise NotTraceable(f"module {val.__name__} used")
            continue
        if hasattr(val, "py_func") or (
                isinstance(val, types.FunctionType)
                and not (val.__module__ or "").startswith(("numpy",
                                                           "numba"))):
            subs[name] = _traced_copy(val, done)
    if subs:
        copy = types.FunctionType(py.__code__, {**glb, **subs}, py.__name__,
                                  py.__defaults__, py.__closure__)
        done[fun] = copy
    return copy


def _names(code):
    names = set(code.co_names)
    for const in code.co_consts:
        if isinstance(const, types.CodeType):
            names |= _names(const)
    return names


def leaves(tape, texts):
    """An object array of the leaves reading each source of `texts`."""
    a = slots(len(texts))
    for i, text in enumerate(texts):
        a[i] = tape.leaf(text)
    return a


def source(v):
    """Source of a recorded or concrete value."""
    return _src(v)


def trace(fun, args, tape=None):
    """Run `fun(*args)` recording its operations on `tape` (a new one when
    None); `args` hold :class:`Sym` values, object arrays of them, and
    concrete structure. Returns ``(tape, result)``.

    Raises
    ------
    NotTraceable
        Where the kernel's course depends on a run-time value, or it calls
        something other than numpy's elementwise functions and plain
        Python functions.
    """
    tape = Tape() if tape is None else tape
    copy = _traced_copy(fun, {})
    try:
        with np.errstate(all="ignore"):
            result = copy(*args)
    except NotTraceable:
        raise
    except (TypeError, ValueError, IndexError, ArithmeticError) as exc:
        raise NotTraceable(f"{type(exc).__name__}: {exc}") from exc
    return tape, result


def render(tape, outputs, indent="    ", keep=()):
    """Source lines computing `outputs` (``[(destination source,
    value)]``): the recorded statements they need, in order, then the
    stores; the values `keep` are computed too."""
    live = set()
    for v in [v for _, v in outputs] + list(keep):
        if isinstance(v, Sym):
            live.add(v.name)
    for name, expr, deps in reversed(tape.lines):
        if name in live:
            live.update(deps)
    lines = [f"{indent}{name} = {expr}"
             for name, expr, deps in tape.lines if name in live]
    lines += [f"{indent}{dest} = {_src(v)}" for dest, v in outputs]
    return lines
