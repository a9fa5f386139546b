"""Compiled helpers of the numba backend (optional extra ``iictrl[fast]``).

iictrl's own blocks are not here: each block's equations are written once,
beside the block (the plants in :mod:`iictrl.plants`, the filters in
:mod:`iictrl.filters`, the law in :mod:`iictrl.backstepping`), and the
numba backend compiles those functions. What stays here are the pieces
that have no numpy twin in iictrl:

* :func:`linear_update`, :func:`linear_output`: python-control's
  `StateSpace` blocks (actuators, prefilters, low-passes), evaluated from
  their matrices, ``p = [n, m, ny, A, B, C, D]`` (row-major);
* :func:`states_output`, y = x;
* :func:`all_finite`, the guard of the generated right-hand side.

Importing this module requires numba.
"""

import math

import numpy as np
from . import cache as _cache

__all__ = []          # internal: reached through iictrl.backends.fused

# cached in iictrl's private folder, never in numba's own locations
# (iictrl.backends.cache); decided once, at import
_ROOT = _cache.cache_dir()
_jit = _cache.njit(_ROOT, nogil=True, error_model="numpy")
# the small kernels of one case are inlined into the generated right-hand
# side: as calls they cost about 55 ns each (a 2-state linear block), and
# the AHV loop calls six of them and the guard twice (measured: 2.44 µs
# a call before, 2.15 µs after, the same numbers)
_inline = _cache.njit(_ROOT, nogil=True, error_model="numpy",
                      inline="always")


# -- linear blocks and command filters ---------------------------------------
@_inline
def _affine(p, a, b, rows, x, u, out):
    """M x + N u with M = p[a:], N = p[b:] row-major, `rows` rows (into
    `out`, or a new array when it is None)."""
    n, m = x.shape[0], u.shape[0]
    if out is None:
        out = np.empty(rows)
    for i in range(rows):
        acc = 0.0
        for j in range(n):
            acc += p[a + i * n + j] * x[j]
        for j in range(m):
            acc += p[b + i * m + j] * u[j]
        out[i] = acc
    return out


@_inline
def linear_update(t, x, u, p, out=None):
    """dx = A x + B u; p = [n, m, ny, A (row-major), B, C, D]; into
    `out` when given."""
    n = int(p[0])
    return _affine(p, 3, 3 + n * n, n, x, u, out)


@_inline
def linear_output(t, x, u, p, out=None):
    """y = C x + D u (same packing as :func:`linear_update`); into `out`
    when given."""
    n, m, ny = int(p[0]), int(p[1]), int(p[2])
    c = 3 + n * n + n * m
    return _affine(p, c, c + ny * n, ny, x, u, out)


@_inline
def states_output(t, x, u, p, out=None):
    """y = x (filters, actuators, the MDS plant); into `out` when
    given."""
    if out is None:
        return x.copy()
    out[:] = x
    return out


@_inline
def all_finite(a):
    """True when every entry of the vector `a` is finite (an indexed
    loop: iterating ``a.flat`` costs about 7 ns an entry)."""
    for i in range(a.shape[0]):
        if not math.isfinite(a[i]):
            return False
    return True


# -- the lockstep batch: one call evaluates every case of a slice ------------
# (arrays of the generated ``evaluate_batch`` have the cases on their last
# axis: x (nstates, B), z (signals, B); the blocks' own kernels are written
# elementwise and take these rows as they are; the linear blocks and the
# guards below are the ones that need a twin)
@_jit
def _affine_batch(p, a, b, rows, x, u, out):
    """M x + N u for every column (case) of x (n, B) and u (m, B), summed
    in :func:`_affine`'s order (the same numbers, case by case)."""
    n, m, B = x.shape[0], u.shape[0], x.shape[1]
    if out is None:
        out = np.empty((rows, B))
    for i in range(rows):
        for c in range(B):
            out[i, c] = 0.0
        for j in range(n):
            g = p[a + i * n + j]
            for c in range(B):
                out[i, c] += g * x[j, c]
        for j in range(m):
            g = p[b + i * m + j]
            for c in range(B):
                out[i, c] += g * u[j, c]
    return out


@_jit
def linear_update_batch(t, x, u, p, out=None):
    """:func:`linear_update` for every case (columns of x and u)."""
    n = int(p[0])
    return _affine_batch(p, 3, 3 + n * n, n, x, u, out)


@_jit
def linear_output_batch(t, x, u, p, out=None):
    """:func:`linear_output` for every case (columns of x and u)."""
    n, m, ny = int(p[0]), int(p[1]), int(p[2])
    c = 3 + n * n + n * m
    return _affine_batch(p, c, c + ny * n, ny, x, u, out)


@_jit
def finite_columns(a, ok):
    """Clear ok[c] for every column c of `a` (rows, B) with an entry that
    is not finite.

    Each column's sum of ``a[i, c] * 0.0``: ±0 when every entry is finite,
    NaN when one is NaN or ±inf. A loop without a branch, which the
    compiler vectorizes over the columns: 2.6 against 9.3 µs for 161 rows
    of 64 cases with a test of each entry (measured 2026-12-18).
    """
    acc = np.zeros(a.shape[1])
    for i in range(a.shape[0]):
        for c in range(a.shape[1]):
            acc[c] += a[i, c] * 0.0
    for c in range(a.shape[1]):
        if acc[c] != 0.0:          # NaN
            ok[c] = 0


@_jit
def clear_where(ok, nbad):
    """Clear ok[c] where nbad[c] != 0 (a controller's count of vanishing
    ĝ per case)."""
    for c in range(ok.shape[0]):
        if nbad[c] != 0:
            ok[c] = 0
