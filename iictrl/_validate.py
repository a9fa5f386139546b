"""Argument checks shared by the block factories.

Every check raises ``ValueError`` (bad value) or ``TypeError`` (bad type)
with the argument's name and the allowed range in the message.
"""

import numbers

import numpy as np

__all__ = []


def as_real_array(value, name, shape=None, allow_inf=False):
    """Return `value` as a float array, rejecting NaN (and inf unless allowed).

    `shape` broadcasts a scalar to that shape and checks arrays against it.
    """
    if isinstance(value, (str, bytes)) or value is None:
        raise TypeError(f"{name} must be a real number or array of real "
                        f"numbers, got {value!r}")
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a real number or array of real "
                        f"numbers, got {value!r}") from None
    if shape is not None:
        if arr.ndim == 0:
            arr = np.full(shape, float(arr))
        elif arr.shape != tuple(np.atleast_1d(shape)):
            raise ValueError(f"{name} must have shape {shape} (or be a "
                             f"scalar), got shape {arr.shape}")
    if np.isnan(arr).any():
        raise ValueError(f"{name} must not contain NaN, got {value!r}")
    if not allow_inf and np.isinf(arr).any():
        raise ValueError(f"{name} must be finite, got {value!r}")
    return arr


def positive(value, name, shape=None, allow_inf=False):
    """Real array with every entry > 0."""
    arr = as_real_array(value, name, shape, allow_inf=allow_inf)
    if (arr <= 0).any():
        raise ValueError(f"{name} must be > 0 (allowed range (0, inf)), "
                         f"got {value!r}")
    return arr


def nonnegative(value, name, shape=None):
    """Finite real array with every entry >= 0."""
    arr = as_real_array(value, name, shape)
    if (arr < 0).any():
        raise ValueError(f"{name} must be >= 0 (allowed range [0, inf)), "
                         f"got {value!r}")
    return arr


def positive_diagonal(value, name, size):
    """Diagonal of a positive-definite diagonal matrix of order `size`.

    Accepts a scalar (times identity), a vector of diagonal entries, or a
    square matrix that must be diagonal.
    """
    arr = as_real_array(value, name)
    if arr.ndim == 2:
        if arr.shape != (size, size):
            raise ValueError(f"{name} must be a {size}x{size} diagonal "
                             f"matrix, got shape {arr.shape}")
        if not np.array_equal(arr, np.diag(np.diag(arr))):
            raise ValueError(f"{name} must be diagonal (off-diagonal "
                             f"entries zero)")
        arr = np.diag(arr).copy()
    elif arr.ndim == 0:
        arr = np.full(size, float(arr))
    elif arr.ndim != 1 or arr.shape[0] != size:
        raise ValueError(f"{name} must be a scalar, a length-{size} vector "
                         f"of diagonal entries or a {size}x{size} diagonal "
                         f"matrix, got shape {arr.shape}")
    if (arr <= 0).any():
        raise ValueError(f"{name} must be positive definite: every diagonal "
                         f"entry > 0 (allowed range (0, inf)), got {value!r}")
    return arr


def real_scalar(value, name, low=None, high=None, low_open=False,
                high_open=False):
    """A finite real scalar, optionally inside [low, high]."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number, got {value!r}")
    value = float(value)
    if not np.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    lo_bad = low is not None and (value <= low if low_open else value < low)
    hi_bad = high is not None and (value >= high if high_open
                                   else value > high)
    if lo_bad or hi_bad:
        lb = "(" if low_open else "["
        hb = ")" if high_open else "]"
        lo = "-inf" if low is None else low
        hi = "inf" if high is None else high
        raise ValueError(f"{name} must be in {lb}{lo}, {hi}{hb}, "
                         f"got {value!r}")
    return value


def signal_names(value, name, count=None):
    """A tuple of distinct, non-empty signal names."""
    if isinstance(value, str):
        value = (value,)
    try:
        names = tuple(value)
    except TypeError:
        raise TypeError(f"{name} must be a string or a sequence of "
                        f"strings, got {value!r}") from None
    for item in names:
        if not isinstance(item, str) or not item:
            raise TypeError(f"{name} must contain non-empty strings, got "
                            f"{item!r}")
    if len(set(names)) != len(names):
        raise ValueError(f"{name} must not repeat a name, got {names}")
    if count is not None and len(names) != count:
        raise ValueError(f"{name} must have {count} entries, got "
                         f"{len(names)}")
    return names


def kernel_values(out, rows, what):
    """What a block's kernel returned, as a float vector of `rows` values;
    ValueError naming the kernel (`what`) when it returned None, something
    that is not numbers, or another count."""
    import numpy as np
    if out is None:
        raise ValueError(f"{what} returned None; it must return {rows} "
                         f"values (an array, or the `out` it fills)")
    try:
        arr = np.asarray(out, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"{what} returned {type(out).__name__} "
                         f"{out!r:.60}, not {rows} numbers") from None
    if arr.shape != (rows,):
        raise ValueError(f"{what} returned {arr.size} values, expected "
                         f"{rows}")
    return arr
