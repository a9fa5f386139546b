"""Bring your own block: one definition, every backend.

A block of your own (a plant, an actuator, a sensor model) is written once,
as two plain functions in python-control's ``(t, x, u, params)`` form,

.. code-block:: python

    def update(t, x, u, p):     # dx/dt, one entry per state
        return np.array([x[1], -p.k * x[0] - p.c * x[1] + u[0] / p.m])

    def output(t, x, u, p):     # outputs
        return np.array([x[0]])

where `x` and `u` are 1-D float arrays (states and inputs in the order
given) and `p` holds the parameters by name (a namedtuple: ``p.k``). From
these :func:`fast_nlsys` makes a python-control `NonlinearIOSystem`, so
`control.interconnect`, `input_output_response`, `linearize` and
`find_operating_point` see an ordinary block, and the same two functions
serve the fast paths:

* ``compile_system(loop, backend='numba')`` compiles them with numba
  (extra ``iictrl[fast]``) into the loop's one generated right-hand side
  and integrates the whole run in compiled code;
* :func:`~iictrl.backends.compiled.simulate_batch` evaluates the block for
  every case of a batch, through the compiled functions when numba is
  there.

A function may also take a last argument ``out=None``, an array to write
its result into (returning it): the numba backend then passes slices of
its own buffers, so a call allocates nothing (an allocation costs about
30 ns); the other paths call it without ``out``.

Written elementwise, so that it also takes `x` and `u` with a last axis
over cases,

.. code-block:: python

    def update(t, x, u, p, out=None):
        if out is None:
            out = np.empty((2,) + x.shape[1:])
        out[0] = x[1]
        out[1] = -p.k * x[0] - p.c * np.abs(x[1]) * x[1] + u[0] / p.m
        return out

a function also serves the numpy batch path, which calls it once with
arrays over all cases.

The numba backend first traces each function
(:mod:`iictrl.backends.trace`): it runs it once in Python on symbolic
floats and writes the floating-point operations it performs, in order,
into the generated code (every parameter is still read at run time).
A function written for one case (``np.array([...])`` of scalars, the
built-in ``abs``, loops over a fixed size) is then straight-line code,
fast for one case and in the lockstep batches
(``simulate_batch(..., lockstep=...)``: the cases of a thread integrated
together) alike. A function whose course depends on a value (an ``if``
on a state or a parameter, an index computed from one) cannot be traced
and is compiled by numba as written: keep it in the numpy subset numba
supports (scalar arithmetic, ``np.sin``, ``np.array([...])`` of scalars,
loops). Written for one case, it then runs case by case in batches, with
the same numbers; one numba cannot compile is named in a ValueError when
the loop is compiled with ``backend='numba'``, and every other backend
still works.

:func:`regressor` does the same for the regressors φ_i1, φ_i2 and the
drift f0_i of a :class:`~iictrl.backstepping.StrictFeedbackStep`, so a
controller built for your plant reaches the numba backend too.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import collections
import dis
import keyword

import numpy as np

from ._validate import as_real_array
from ._validate import kernel_values
from .backends.fused import _jitted, numba_available
from .backends.ordered import Block, BlockKernel, RegressorKernel

__all__ = ["fast_nlsys", "regressor", "FastNonlinearIOSystem",
           "KernelRegressor"]


def _fields(params, what):
    """``((name, shape), ...)`` and the float values of a parameter
    dict."""
    params = {} if params is None else params
    if not isinstance(params, dict):
        raise TypeError(f"{what}: params must be a dict {{name: value}}, "
                        f"got {type(params).__name__}")
    fields, values = [], {}
    for name, val in params.items():
        if not (isinstance(name, str) and name.isidentifier()
                and not keyword.iskeyword(name) and not name.startswith("_")):
            raise ValueError(f"{what}: parameter name {name!r} must be a "
                             f"Python identifier not starting with '_' "
                             f"(the kernel reads it as p.{name})")
        arr = as_real_array(val, f"{what}: params[{name!r}]")
        fields.append((name, arr.shape))
        values[name] = arr
    return tuple(fields), values


def _reads_argument(fun, index):
    """Whether the code of `fun` reads its positional argument `index`
    (False only when it provably does not: no instruction loads it)."""
    py = getattr(fun, "py_func", fun)
    code = getattr(py, "__code__", None)
    if code is None or index >= code.co_argcount:
        return True
    name = code.co_varnames[index]
    if {"locals", "eval", "exec", "vars"} & set(code.co_names):
        return True
    return any(ins.opname.startswith("LOAD") and ins.argval == name
               or name in (ins.argval if isinstance(ins.argval, tuple)
                           else ())
               for ins in dis.get_instructions(code))


class _Record:
    """The parameters of one kernel as the namedtuple `p` it reads, built
    from a parameter dict (internal)."""

    def __init__(self, fields, owner):
        self.fields = fields
        self.names = tuple(f for f, _ in fields)
        self.owner = owner
        self.type = collections.namedtuple("params", self.names)

    # the namedtuple type is made here, not importable by name: a pickle
    # holds the fields and the type is made again when it is loaded
    def __getstate__(self):
        state = dict(self.__dict__)
        del state["type"]
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self.type = collections.namedtuple("params", self.names)

    def check(self, params):
        """Shapes and finiteness of run-time values (scalars or arrays of
        the declared shape; in batches with a leading case axis)."""
        for name, shape in self.fields:
            arr = np.asarray(params[name], dtype=float)
            if arr.shape != shape and arr.shape[1:] != shape:
                raise ValueError(f"{name} must have shape {shape} (or "
                                 f"(N,) + {shape} over the cases of a "
                                 f"batch), got {arr.shape}")
            if not np.isfinite(arr).all():
                raise ValueError(f"{name} must be finite, got "
                                 f"{params[name]!r}")

    def one(self, params):
        """The namedtuple for one case."""
        return self.type(*(_value(params[n], s) for n, s in self.fields))

    def cases(self, params, n):
        """The namedtuples of n cases (per-case values have a leading axis
        of length n)."""
        cols = []
        for name, shape in self.fields:
            arr = np.asarray(params[name], dtype=float)
            if arr.shape == shape:
                cols.append([_value(arr, shape)] * n)
            elif arr.shape == (n,) + shape:
                cols.append([_value(a, shape) for a in arr])
            else:
                raise ValueError(f"{self.owner}: parameter {name!r} has "
                                 f"shape {arr.shape}; a batch of {n} cases "
                                 f"needs {shape} or {(n,) + shape}")
        return [self.type(*vals) for vals in zip(*cols)] if cols else \
            [self.type()] * n

    def pack(self, params):
        """Float vector of one case's values, in field order."""
        if not self.fields:
            return np.zeros(0)
        return np.concatenate([np.asarray(params[n], float).ravel()
                               for n, _ in self.fields])


def _value(arr, shape):
    arr = np.asarray(arr, dtype=float)
    return float(arr) if shape == () else np.ascontiguousarray(arr)


class _Call:
    """A kernel called in python-control's form ``f(t, x, u, params)``
    (internal): the Python function for single cases, the compiled one
    (when numba is there) case by case for batches."""

    def __init__(self, fun, record, rows, what):
        self.fun = getattr(fun, "py_func", fun)
        self.kernel = fun
        self.record = record
        self.rows = rows
        self.what = what
        self._compiled = None

    def __call__(self, t, x, u, params):
        out = self.fun(t, np.asarray(x, float), np.asarray(u, float),
                       self.record.one(params))
        return kernel_values(out, self.rows, self.what)

    def batch(self, t, X, U, params):
        n = X.shape[1]
        fun = self.compiled() if numba_available() else self.fun
        Xt, Ut = np.ascontiguousarray(X.T), np.ascontiguousarray(U.T)
        out = np.empty((self.rows, n))
        for c, p in enumerate(self.record.cases(params, n)):
            out[:, c] = kernel_values(fun(t, Xt[c], Ut[c], p), self.rows,
                                self.what)
        return out

    def compiled(self):
        """The numba dispatcher of the kernel (jitted once; needs
        numba)."""
        if self._compiled is None:
            self._compiled = _jitted(self.kernel)
        return self._compiled


class FastNonlinearIOSystem(Block):
    """A python-control `NonlinearIOSystem` defined by kernel functions
    (made by :func:`fast_nlsys`; see the module doc).

    Attributes
    ----------
    kernel_update, kernel_output : callable or None
        The functions as given (``f(t, x, u, p)``).
    param_fields : tuple of (str, tuple)
        Parameter names and shapes, the fields of `p`.
    """

    def __init__(self, updfcn, outfcn, record, feedthrough, **kwargs):
        self.kernel_update, self.kernel_output = updfcn, outfcn
        self.param_fields = record.fields
        self._record = record
        label = f"block '{kwargs.get('name') or 'fast_nlsys'}'"
        count = {key: val if isinstance(val, int) else len(val)
                 for key, val in kwargs.items()
                 if key in ("states", "outputs")}
        self._upd = None if updfcn is None else _Call(
            updfcn, record, count["states"], f"{label}: updfcn")
        self._outcall = None if outfcn is None else _Call(
            outfcn, record, count["outputs"], f"{label}: outfcn")
        if outfcn is None and count["outputs"] != count["states"]:
            raise ValueError(f"{label}: without outfcn the outputs are the "
                             f"states; got {count['outputs']} outputs for "
                             f"{count['states']} states")
        if updfcn is None:
            kwargs.pop("states", None)     # python-control: no states then
        super().__init__(
            self._upd, self._outcall, feedthrough=feedthrough,
            kernel=self._kernel, param_check=record.check,
            batch=(None if self._upd is None else self._upd.batch,
                   None if self._outcall is None else self._outcall.batch),
            **kwargs)

    def _kernel(self, params):
        return BlockKernel(
            None if self._upd is None else self._upd.compiled(),
            None if self._outcall is None else self._outcall.compiled(),
            self._record.pack(params), self.param_fields)


def fast_nlsys(updfcn: Callable | None, outfcn: Callable | None = None, *,
               states: int | Sequence[str] | None = None,
               inputs: int | Sequence[str],
               outputs: int | Sequence[str] | None = None,
               params: Mapping | None = None, name: str | None = None,
               feedthrough: bool | None = None) -> FastNonlinearIOSystem:
    """A python-control block from kernel functions, for every backend.

    Parameters
    ----------
    updfcn : callable or None
        ``updfcn(t, x, u, p) -> dx``: t [s], x the states and u the inputs
        (1-D float arrays, in the order of `states` and `inputs`), `p` the
        parameters by name (``p.k``); returns dx/dt [state unit/s], one
        entry per state. None for a block without states.
    outfcn : callable, optional
        ``outfcn(t, x, u, p) -> y``, one entry per output; None: the
        outputs are the states.
    states : int or list of str
        State names (or count), as in `control.nlsys`; required with an
        `updfcn`, ignored (no states) without one.
    inputs : int or list of str
        Input names (or count).
    outputs : int or list of str, optional
        Output names (default: the state names, for ``outfcn=None``).
    params : dict, optional
        ``{name: value}``, floats or arrays; the block's default
        parameters, which python-control's ``params=`` overrides at run
        time (in a batch, a value may carry a leading case axis).
    name : str, optional
        Block name.
    feedthrough : bool, optional
        Whether the outputs depend directly on the inputs. Default: True
        when `outfcn` reads its argument `u` (found from its code), False
        when it does not or there is no `outfcn`. A block without
        feedthrough closes a loop without an algebraic loop.

    Returns
    -------
    FastNonlinearIOSystem
        A `control.NonlinearIOSystem`.

    Raises
    ------
    ValueError, TypeError
        A parameter name that is not an identifier, a value that is not a
        finite real, or outputs that do not match.

    Examples
    --------
    A mass-spring-damper, its step response on the compiled path:

    >>> import numpy as np, iictrl
    >>> def update(t, x, u, p):
    ...     return np.array([x[1], (u[0] - p.k * x[0] - p.c * x[1]) / p.m])
    >>> msd = iictrl.fast_nlsys(update, None, states=['pos', 'vel'],
    ...                         inputs=['F'], name='msd',
    ...                         params={'m': 1.0, 'k': 4.0, 'c': 1.0})
    >>> msd.dynamics(0.0, [0.5, 0.0], [1.0])
    array([ 0., -1.])
    """
    if updfcn is None and outfcn is None:
        raise ValueError("fast_nlsys needs updfcn, outfcn or both")
    for fun, what in ((updfcn, "updfcn"), (outfcn, "outfcn")):
        if fun is not None and not callable(fun):
            raise TypeError(f"{what} must be callable, got {fun!r}")
    label = f"block '{name}'" if name else "fast_nlsys"
    fields, values = _fields(params, label)
    record = _Record(fields, owner=label)
    if updfcn is None:
        states = 0
    elif states is None:
        raise ValueError(f"{label}: give states (names or count) for an "
                         f"updfcn")
    if outputs is None:
        outputs = states if outfcn is None else None
        if outputs is None:
            raise ValueError(f"{label}: give outputs (names or count) for "
                             f"an outfcn")
    if feedthrough is None:
        feedthrough = outfcn is not None and _reads_argument(outfcn, 2)
    return FastNonlinearIOSystem(
        updfcn, outfcn, record, bool(feedthrough), states=states,
        inputs=inputs, outputs=outputs, params=dict(values), name=name)


class KernelRegressor:
    """A regressor or drift of a
    :class:`~iictrl.backstepping.StrictFeedbackStep` defined by one kernel
    function (made by :func:`regressor`).

    Called as the builder calls its callables, ``phi(s)`` with `s`
    mapping signal names to values (scalars, or arrays over the cases of
    a batch); the numba backend calls the compiled kernel.
    """

    #: Accepts arrays over the cases (StrictFeedbackModel's `vectorized`).
    batch_safe = True

    def __init__(self, fun, signals, record):
        self.fun = getattr(fun, "py_func", fun)
        self.kernel = fun
        self.signals = tuple(signals)
        self.record = record
        self.params = {}
        self._compiled = None

    def __call__(self, s):
        vals = [np.asarray(s[n], dtype=float) for n in self.signals]
        p = self.record.one(self.params)
        if all(v.ndim == 0 for v in vals):
            return np.asarray(self.fun(np.array(vals, float), p), float)
        cols = np.broadcast_arrays(*vals)
        n = cols[0].shape[0]
        out = [np.asarray(self.fun(np.array([c[k] for c in cols]), p),
                          float) for k in range(n)]
        return np.stack(out, axis=-1)

    def _iictrl_kernel(self):
        if self._compiled is None:
            self._compiled = _jitted(self.kernel)
        return RegressorKernel(self._compiled, self.signals,
                               self.record.pack(self.params),
                               self.record.fields)


def regressor(fun: Callable, signals: Sequence[str],
              params: Mapping | None = None) -> KernelRegressor:
    """A regressor φ(s), or drift f0(s), from one kernel function.

    Parameters
    ----------
    fun : callable
        ``fun(s, p)``: `s` the values of `signals` (1-D float array, in
        that order), `p` the constants by name (``p.g``); returns the
        regressor (1-D array, one entry per parameter of θ it multiplies)
        or the drift (float).
    signals : sequence of str
        The measured signals the regressor reads, by name (a step's state,
        the applied input, or a step's further `signals`).
    params : dict, optional
        Constants ``{name: float or array}``.

    Returns
    -------
    KernelRegressor
        Pass it as ``phi1``, ``phi2`` or ``drift`` of a
        :class:`~iictrl.backstepping.StrictFeedbackStep`.
    """
    if not callable(fun):
        raise TypeError(f"fun must be callable, got {fun!r}")
    if isinstance(signals, str) or not all(isinstance(s, str)
                                           for s in signals):
        raise TypeError(f"signals must be a sequence of signal names, got "
                        f"{signals!r}")
    label = f"regressor {getattr(fun, '__name__', fun)!r}"
    fields, values = _fields(params, label)
    reg = KernelRegressor(fun, signals, _Record(fields, owner=label))
    reg.params = values
    return reg
