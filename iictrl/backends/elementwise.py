"""Helpers of the block equations, which are written once for every backend.

Each equation of a block (a plant's rates, a regressor, the adaptive law) is
one plain Python function in the numpy subset numba compiles, written
elementwise over cases: the numpy paths call it with floats for one case or
with arrays whose last axis runs over the cases of a batch, and the numba
backend (:mod:`iictrl.backends.fused`) compiles it, with the helpers here, and
calls it with one case's floats. Constants reach it by name, as a namedtuple
(:class:`Record`).

A function that returns an array takes a last argument ``out=None`` and
makes its result with ``rows(ref, n, out)``: the numpy paths call it
without ``out`` (a new array), the numba backend passes a slice of the
buffers of its generated right-hand side, so a call allocates nothing
(numba prunes the ``out is None`` branch for an array argument).
"""

import collections

import numpy as np

from .ordered import RegressorKernel

__all__ = []          # internal


def rows(ref, n, out=None):
    """An empty array of n rows shaped like the rows of `ref`: (n,) when
    `ref` is 1-D (one case), (n, N) when it is (k, N) (N cases); or
    `out`, when given (the buffer a caller passes a kernel to write its
    result into: the compiled right-hand side allocates nothing per call).
    """
    if out is None:
        return np.empty((n,) + ref.shape[1:])
    return out


def clip(v, lo, hi):
    """min(max(v, lo), hi), elementwise, NaN kept (numpy's minimum and
    maximum propagate it)."""
    return np.minimum(np.maximum(v, lo), hi)


_TYPES = {}


def record_type(typename, names):
    """The namedtuple type of a kernel's constants (one per name set)."""
    names = tuple(names)
    key = (typename, names)
    if key not in _TYPES:
        _TYPES[key] = collections.namedtuple(typename, names)
    return _TYPES[key]


def as_tuple(value):
    """An array as nested tuples of floats (a scalar as a float)."""
    a = np.asarray(value, dtype=float)
    return float(a) if a.ndim == 0 else tuple(as_tuple(r) for r in a)


class Record:
    """Named constants of one kernel: the namedtuple `value` its numpy
    callers pass as `p`, and for the numba backend the packed floats
    `packed` with their `fields`.

    Array constants are held as nested tuples of floats (``p.lower[c]``,
    ``p.n_eta[i][j]``) on every backend: compiled code builds a tuple from
    the packed floats at no cost, where an array view costs a reference
    count on each call.

    Parameters
    ----------
    typename : str
        Name of the namedtuple type.
    **values : float or array_like
        The constants, by the name the kernel reads (``p.name``).
    """

    def __init__(self, typename, **values):
        self.typename = typename
        names = tuple(values)
        arrays = [np.asarray(v, dtype=float) for v in values.values()]
        self.fields = tuple((n, a.shape) if a.ndim == 0 else
                            (n, a.shape, "tuple")
                            for n, a in zip(names, arrays))
        self.value = record_type(typename, names)(
            *(as_tuple(a) for a in arrays))
        self.packed = np.concatenate([a.ravel() for a in arrays]
                                     + [np.zeros(0)])

    def __reduce__(self):
        # the namedtuple type is made at run time: pickle the values
        return (_rebuild, (self.typename, self.value._asdict()))


def _rebuild(typename, values):
    return Record(typename, **values)


class SignalFunctions:
    """Base of an object whose methods are regressors or drifts of a
    :class:`~iictrl.backstepping.StrictFeedbackStep`, each written once
    as ``f(s, p)``: a subclass gives :meth:`kernel_of` and a
    :class:`Record` ``record`` of its constants. The builder calls the
    methods with its mapping of measured signals; the numba backend asks
    ``_iictrl_kernel`` for the function to compile."""

    record = None

    def kernel_of(self, name):
        """``(function, names of the signals it reads, in order)`` of the
        method `name`."""
        raise NotImplementedError

    def call(self, name, s):
        """The method `name` at the signals `s` ({name: float or array
        over cases})."""
        fun, signals = self.kernel_of(name)
        return fun(np.array([s[n] for n in signals], dtype=float),
                   self.record.value)

    def _iictrl_kernel(self, name):
        fun, signals = self.kernel_of(name)
        return RegressorKernel(fun, signals, self.record.packed,
                               self.record.fields)
