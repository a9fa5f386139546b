"""Compiled integrators of the numba backend: Dormand-Prince 5(4) for
whole single runs, fixed-step RK4 for batches (slices of the cases on
threads).

Both take the right-hand side as a C function pointer (:data:`EVALUATE`: the
``evaluate_c`` wrapper each module of :mod:`iictrl.backends.fused` generates
around its one-pass ``evaluate``), so they are compiled once for every system
and cached by numba like :mod:`iictrl.backends.kernels` (importing this module
requires numba). Calling through the pointer costs about 0.1 µs a call and
keeps numba from compiling the integrator again, with the whole right-hand side
inlined, for every structure (which took 15 to 35 s).

The method is the explicit Runge-Kutta pair of Dormand and Prince with
Shampine's quartic dense output, with the step-size control of Hairer,
Nørsett and Wanner (Solving ODEs I, Sec. II.4): the error of the embedded
4th-order solution in the root-mean-square norm scaled by
``atol + rtol·max(|y|, |y_new|)``, safety factor 0.9, step factors in
[0.2, 10] (at most 1 right after a rejection), and the same automatic
first step. These are the choices of `scipy.integrate.RK45`, so a run
here takes the steps :func:`iictrl.simulate` takes with scipy's solver
(``tests/test_integrators.py`` and ``tests/test_fused.py`` compare the
two), and the guards behave as in
``iictrl.simulation._integrate``: a guard that trips inside a trial
stage makes the step fail its error test (the stage's derivative is NaN);
after a trip the steps are bounded to a quarter of the way to it, and the
trip is the solution's when that bound reaches the spacing of
floating-point numbers.

Inputs are interpolated linearly between the output times (``linear``)
or held over each interval (zero-order hold: one solver run per interval,
the step size carried over), as in :func:`iictrl.simulate`.

Result codes of :func:`rk45_run` (first value returned):

=====  ================================================================
``0``  finished
``1``  a guard (``evaluate``'s ``ok`` flag: a non-finite signal or
       derivative, a controller's |ĝ| below g_min) stopped the run; the
       buffer ``trip`` holds ``[t, x, u]`` of the evaluation that tripped
``2``  the accepted state is not finite
``3``  the step size fell below the spacing of floating-point numbers
=====  ================================================================
"""

import numpy as np
from numba import types
from numba.extending import overload

from . import cache as _cache

__all__ = []          # internal: reached through iictrl.backends.fused

# cached in iictrl's private folder, never in numba's own locations
# (iictrl.backends.cache); decided once, at import
_jit = _cache.njit(_cache.cache_dir(), nogil=True, error_model="numpy")

#: Signature of the right-hand side the integrators call: the C-callable
#: wrapper (``evaluate_c``) of a generated module's ``evaluate``:
#: ``ok = f(t, x, u, P, I, want_dx, z, dx)`` with pointers to the state,
#: inputs, parameter vectors and the signal and derivative buffers it
#: fills (z holds the signals, then the function's scratch: its length is
#: the `nz` the integrators are given); ok is 1, or 0 when a guard
#: tripped. Called through the pointer, so these functions are compiled
#: once (and cached) for every system.
EVALUATE = types.int32(
    types.float64, types.CPointer(types.float64),
    types.CPointer(types.float64), types.CPointer(types.float64),
    types.CPointer(types.int64), types.int64, types.CPointer(types.float64),
    types.CPointer(types.float64))

#: Signature of the lockstep-batch right-hand side (``evaluate_batch_c``
#: of a generated module): ``f(t, B, x, u, P, Pc, I, want_dx, z, dx,
#: ok)``, the arrays of :data:`EVALUATE` with the B cases of a slice on a
#: last axis (x (nstates, B), z (nz, B), ...), ``Pc`` (nP, B) the
#: parameter vectors per case (the generated code reads from it the
#: parameters that may differ per case, the rest from the shared ``P``)
#: and ``ok`` (int64[B]) set to 1, or 0 for a case that tripped a guard.
EVALUATE_BATCH = types.int32(
    types.float64, types.int64, types.CPointer(types.float64),
    types.CPointer(types.float64), types.CPointer(types.float64),
    types.CPointer(types.float64), types.CPointer(types.int64), types.int64,
    types.CPointer(types.float64), types.CPointer(types.float64),
    types.CPointer(types.int64))

#: Entries of the statistics vector `stats` of :func:`rk45_run`.
STATS = ("nfev", "accepted", "rejected")

#: Result codes of :func:`rk45_run`.
FINISHED, TRIPPED, NONFINITE_STATE, STEP_TOO_SMALL = 0, 1, 2, 3

# Dormand-Prince 5(4): nodes, coefficients, 5th-order weights, error
# weights (5th minus 4th order, with the FSAL stage) and the quartic dense
# output (Shampine's, for the optimum c_6)
_C = np.array([0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0])
_A = np.array([
    [0.0, 0.0, 0.0, 0.0, 0.0],
    [1 / 5, 0.0, 0.0, 0.0, 0.0],
    [3 / 40, 9 / 40, 0.0, 0.0, 0.0],
    [44 / 45, -56 / 15, 32 / 9, 0.0, 0.0],
    [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729, 0.0],
    [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656]])
_B = np.array([35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784,
               11 / 84])
_E = np.array([-71 / 57600, 0.0, 71 / 16695, -71 / 1920, 17253 / 339200,
               -22 / 525, 1 / 40])
_D = np.array([
    [1.0, -8048581381 / 2820520608, 8663915743 / 2820520608,
     -12715105075 / 11282082432],
    [0.0, 0.0, 0.0, 0.0],
    [0.0, 131558114200 / 32700410799, -68118460800 / 10900136933,
     87487479700 / 32700410799],
    [0.0, -1754552775 / 470086768, 14199869525 / 1410260304,
     -10690763975 / 1880347072],
    [0.0, 127303824393 / 49829197408, -318862633887 / 49829197408,
     701980252875 / 199316789632],
    [0.0, -282668133 / 205662961, 2019193451 / 616988883,
     -1453857185 / 822651844],
    [0.0, 40617522 / 29380423, -110615467 / 29380423,
     69997945 / 29380423]])
_SAFETY, _MIN_FACTOR, _MAX_FACTOR = 0.9, 0.2, 10.0
_EXPONENT = -1.0 / 5.0          # −1 / (order of the error estimate + 1)


def _call(rhs, t, x, u, P, I, want_dx, z, dx):
    """``ok = rhs(t, x, u, P, I, want_dx, z, dx)`` for either form of the
    right-hand side: a C function pointer (:data:`EVALUATE`, called with the
    arrays' pointers) or, in an ahead-of-time module, the generated
    ``evaluate`` itself (a jitted function, called with the arrays and
    compiled into the integrator)."""
    raise NotImplementedError("only callable from compiled code")


@overload(_call, jit_options={"error_model": "numpy"})
def _call_impl(rhs, t, x, u, P, I, want_dx, z, dx):
    if isinstance(rhs, types.Dispatcher):
        def direct(rhs, t, x, u, P, I, want_dx, z, dx):
            return rhs(t, x, u, P, I, want_dx != 0, z, dx)
        return direct

    def pointer(rhs, t, x, u, P, I, want_dx, z, dx):
        return rhs(t, x.ctypes, u.ctypes, P.ctypes, I.ctypes, want_dx,
                   z.ctypes, dx.ctypes) != 0
    return pointer


@_jit
def _rms(v):
    acc = 0.0
    for i in range(v.size):
        acc += v[i] * v[i]
    return np.sqrt(acc / v.size)


@_jit
def _finite(v):
    for i in range(v.size):
        if not np.isfinite(v[i]):
            return False
    return True


@_jit
def _input(t, T, U, linear, kz, last, u):
    """Inputs at t into u: U[kz] held, or interpolated linearly on T
    (interval cached in last[0], as iictrl.simulate does)."""
    if not linear:
        u[:] = U[kz]
        return
    k = last[0]
    if not (T[k - 1] < t and t <= T[k]):
        k = min(max(np.searchsorted(T, t), 1), T.size - 1)
        last[0] = k
    a = (t - T[k - 1]) / (T[k] - T[k - 1])
    for i in range(u.size):
        u[i] = U[k - 1, i] * (1 - a) + U[k, i] * a


@_jit
def _note_trip(trip, t, x, u):
    """``trip = [t, x, u]``: what failed, for the caller to replay (x and
    u may be a column of a lockstep slice)."""
    n, m = x.shape[0], u.shape[0]
    trip[0] = t
    trip[1:1 + n] = x
    trip[1 + n:1 + n + m] = u


@_jit
def _f(t, y, T, U, linear, kz, last, u, rhs, wz, P, I, trip, stats, out):
    """Derivative at (t, y) into out; 1 if a guard tripped there (out is
    then NaN and trip holds [t, y, u]), else 0. A non-finite y (a stage
    after a tripped one) gives NaN without being evaluated."""
    if not _finite(y):
        out[:] = np.nan
        return 0
    _input(t, T, U, linear, kz, last, u)
    stats[0] += 1
    if _call(rhs, t, y, u, P, I, 1, wz, out):
        return 0
    _note_trip(trip, t, y, u)
    out[:] = np.nan
    return 1


@_jit
def _first_step(t0, y0, f0, t_bound, max_step, rtol, atol, T, U, linear,
                kz, last, u, rhs, wz, P, I, trip, stats):
    """Automatic first step (Hairer, Nørsett, Wanner, Sec. II.4)."""
    length = abs(t_bound - t0)
    if y0.size == 0:
        return np.inf
    if length == 0.0:
        return 0.0
    scale = atol + np.abs(y0) * rtol
    d0 = _rms(y0 / scale)
    d1 = _rms(f0 / scale)
    if d0 < 1e-5 or d1 < 1e-5:
        h0 = 1e-6
    else:
        h0 = 0.01 * d0 / d1
    h0 = min(h0, length)
    f1 = np.empty(y0.size)
    _f(t0 + h0, y0 + h0 * f0, T, U, linear, kz, last, u, rhs, wz, P, I, trip,
       stats, f1)
    d2 = _rms((f1 - f0) / scale) / h0
    if d1 <= 1e-15 and d2 <= 1e-15:
        h1 = max(1e-6, h0 * 1e-3)
    else:
        dmax = d2 if d2 > d1 else d1         # a NaN d2 (a trip) is ignored
        h1 = (0.01 / dmax) ** (1.0 / 5.0)
    return min(min(100 * h0, h1), min(length, max_step))


@_jit
def _step(t, y, f, h_abs, t_bound, max_step, rtol, atol, K, y_new, f_new,
          T, U, linear, kz, last, u, rhs, wz, P, I, trip, stats):
    """One accepted step from (t, y) (rejected attempts repeated with a
    smaller step). Returns (success, t_new, h_abs for the next step,
    number of guard trips during the attempts)."""
    n = y.size
    min_step = 10 * abs(np.nextafter(t, np.inf) - t)
    if h_abs > max_step:
        h_abs = max_step
    elif h_abs < min_step:
        h_abs = min_step
    rejected = False
    trips = 0
    ytmp = np.empty(n)
    while True:
        if h_abs < min_step:
            return False, t, h_abs, trips
        t_new = t + h_abs
        if t_new > t_bound:
            t_new = t_bound
        h = t_new - t
        h_abs = abs(h)
        K[0] = f
        for s in range(1, 6):
            for i in range(n):
                acc = 0.0
                for j in range(s):
                    acc += K[j, i] * _A[s, j]
                ytmp[i] = y[i] + acc * h
            trips += _f(t + _C[s] * h, ytmp, T, U, linear, kz, last, u,
                        rhs, wz, P, I, trip, stats, K[s])
        for i in range(n):
            acc = 0.0
            for j in range(6):
                acc += K[j, i] * _B[j]
            y_new[i] = y[i] + h * acc
        trips += _f(t + h, y_new, T, U, linear, kz, last, u, rhs, wz, P, I,
                    trip, stats, f_new)
        K[6] = f_new
        err = 0.0
        for i in range(n):
            acc = 0.0
            for j in range(7):
                acc += K[j, i] * _E[j]
            scale = atol + max(abs(y[i]), abs(y_new[i])) * rtol
            e = acc * h / scale
            err += e * e
        err = np.sqrt(err / n) if n else 0.0
        if err < 1:
            if err == 0:
                factor = _MAX_FACTOR
            else:
                factor = _SAFETY * err ** _EXPONENT
                if not factor < _MAX_FACTOR:
                    factor = _MAX_FACTOR
            if rejected and factor > 1:
                factor = 1.0
            stats[1] += 1
            return True, t_new, h_abs * factor, trips
        factor = _SAFETY * err ** _EXPONENT
        if not factor > _MIN_FACTOR:        # NaN error (a trip): shortest
            factor = _MIN_FACTOR
        h_abs *= factor
        rejected = True
        stats[2] += 1


@_jit
def _dense(X, T, k, j, t_old, t_new, y_old, K):
    """Rows k..j-1 of X at T[k..j-1] inside the step (t_old, t_new]."""
    n = y_old.size
    h = t_new - t_old
    Q = np.zeros((n, 4))
    for i in range(n):
        for m in range(4):
            acc = 0.0
            for s in range(7):
                acc += K[s, i] * _D[s, m]
            Q[i, m] = acc
    for r in range(k, j):
        x = (T[r] - t_old) / h
        p1 = x
        p2 = p1 * x
        p3 = p2 * x
        p4 = p3 * x
        for i in range(n):
            X[r, i] = h * (Q[i, 0] * p1 + Q[i, 1] * p2 + Q[i, 2] * p3
                           + Q[i, 3] * p4) + y_old[i]


@_jit
def _solve(rhs, nz, T, k0, k1, U, linear, x0, first, rtol, atol, max_step,
           P, I, X, trip, stats):
    """One solver run from T[k0] (state x0) to T[k1], rows k0+1..k1 of X
    filled at the output times. Returns (code, time reached, step size
    for a next run)."""
    n = x0.size
    kz = k0
    last = np.ones(1, np.int64)
    u = np.empty(U.shape[1])
    t = T[k0]
    t_bound = T[k1]
    span = t_bound - t
    y = x0.copy()
    f = np.empty(n)
    wz = np.empty(nz)
    if _f(t, y, T, U, linear, kz, last, u, rhs, wz, P, I, trip, stats, f):
        return TRIPPED, t, 0.0             # at the accepted start state
    if not _finite(f):
        return NONFINITE_STATE, t, 0.0
    if first > 0:
        h_abs = min(first, t_bound - t)
    else:
        h_abs = _first_step(t, y, f, t_bound, max_step, rtol, atol, T, U,
                            linear, kz, last, u, rhs, wz, P, I, trip, stats)
    K = np.empty((7, n))
    y_new = np.empty(n)
    f_new = np.empty(n)
    bound = max_step
    lift_at = np.nan
    k = k0 + 1
    while k <= k1:
        t_from = t
        ok, t_new, h_next, trips = _step(t, y, f, h_abs, t_bound, bound,
                                         rtol, atol, K, y_new, f_new, T, U,
                                         linear, kz, last, u, rhs, wz, P, I,
                                         trip, stats)
        if trips and ok:
            # steps bounded to a quarter of the way to the (last) trip
            reach = trip[0] if trip[0] > t_from else t_from + min(bound,
                                                                 span)
            new = min(bound, 0.25 * (reach - t_from))
            if new <= 64 * np.spacing(max(abs(t_from), 1.0)):
                return TRIPPED, t_from, 0.0
            bound = new
            lift_at = t_new + 64 * bound
        if not ok:
            return (TRIPPED if trips else STEP_TOO_SMALL), t, 0.0
        if not _finite(y_new):
            return NONFINITE_STATE, t_new, 0.0
        j = k
        while j <= k1 and T[j] <= t_new:
            j += 1
        if j > k:
            if T[j - 1] == t_new and j - k == 1:
                X[k] = y_new
            else:
                _dense(X, T, k, j, t, t_new, y, K)
                if T[j - 1] == t_new:
                    X[j - 1] = y_new
            k = j
        t = t_new
        y[:] = y_new
        f[:] = f_new
        h_abs = h_next
        if not np.isnan(lift_at) and t >= lift_at and k <= k1:
            bound = max_step           # past the trouble
            lift_at = np.nan
    return FINISHED, t, h_abs


@_jit
def rk45_run(rhs, nz, T, U, linear, x0, rtol, atol, max_step, P, I, X, trip,
             stats):
    """Integrate over the output times T (states into the rows of X).

    Parameters
    ----------
    T : float64[nt]
        Output times [s], increasing.
    U : float64[nt, ninputs]
        Inputs at T.
    linear : bool
        Interpolate the inputs (True) or hold U[k] over [T[k], T[k+1]).
    x0 : float64[nstates]
    rtol, atol, max_step : float
    P, I : the generated ``evaluate``'s parameter vectors.
    X : float64[nt, nstates]
        Filled row by row (row 0 = x0); rows after a failure are left as
        they were (the caller passes NaN).
    trip : float64[1 + nstates + ninputs]
        ``[t, x, u]`` of the last guard trip.
    stats : int64[3]
        Incremented: right-hand-side calls, accepted and rejected steps
        (:data:`STATS`).

    Returns
    -------
    code : int
        :data:`FINISHED`, :data:`TRIPPED`, :data:`NONFINITE_STATE` or
        :data:`STEP_TOO_SMALL`.
    t : float
        Time reached [s].
    """
    X[0] = x0
    if linear:
        code, t, h = _solve(rhs, nz, T, 0, T.size - 1, U, True, x0, -1.0,
                            rtol, atol, max_step, P, I, X, trip, stats)
        return code, t
    h = -1.0
    for k in range(T.size - 1):
        code, t, h_abs = _solve(rhs, nz, T, k, k + 1, U, False,
                                X[k].copy(), h, rtol, atol, max_step, P, I,
                                X, trip, stats)
        if code != FINISHED:
            return code, t
        h = h_abs if h_abs > 0 else -1.0
    return FINISHED, T[T.size - 1]


# -- batches: fixed-step RK4, zero-order hold, parallel over the cases -------

#: Result codes of :func:`rk4_batch` per case (besides FINISHED, TRIPPED
#: and NONFINITE_STATE): the outputs could not be evaluated at a sample.
OUTPUT_TRIPPED = 4


@_jit
def _record(rhs, wz, wdx, k, t, x, u, P, I, nout, usrc, ugain, og, Om, Yc,
            Xc, keep_x):
    """Outputs (and states) of one case at sample k; False if the outputs
    trip a guard."""
    if not _call(rhs, t, x, u, P, I, 0, wz, wdx):
        return False
    z = wz
    full = np.empty(nout + usrc.size)
    full[:nout] = z[:nout]
    for j in range(usrc.size):
        full[nout + j] = z[usrc[j]] * ugain[j]
    _store_outputs(full, og, Om, Yc, k)
    if keep_x:
        Xc[:, k] = x
    return True


@_jit
def _store_outputs(full, og, Om, Yc, k):
    """Yc[:, k] = the recorded outputs of one case from its vector `full`
    of [block outputs; block inputs]: the gather `og`, or (`og` empty)
    the map `Om`."""
    if og.size:
        for r in range(og.size):
            Yc[r, k] = full[og[r]]
    else:
        for r in range(Om.shape[0]):
            acc = 0.0
            for j in range(full.shape[0]):
                acc += Om[r, j] * full[j]
            Yc[r, k] = acc


@_jit
def _stage(q, t, h, x, K, xs):
    """Time of RK4 stage q (1, 2 or 3; stage 0 is x itself) of the step
    [t, t + h], its state into `xs`, as simulate_batch's numpy RK4 forms
    them: for one case (x (n,), K (4, n)) or a lockstep slice (x (n, B),
    K (4, n, B); C-contiguous)."""
    a = h if q == 3 else h / 2
    xf, sf = x.reshape(x.size), xs.reshape(xs.size)
    kf = K[2 if q == 3 else q - 1].reshape(x.size)
    for j in range(xf.size):
        sf[j] = xf[j] + a * kf[j]
    return t + h if q == 3 else t + h / 2


@_jit
def _rk4_case(rhs, nz, T, U, x0, P, I, msub, nout, usrc, ugain, og, Om, Yc,
              Xc, keep_x, trip):
    """One case of :func:`rk4_batch`. Returns (code, time of the failure:
    the start of the step, or the sample)."""
    x = x0.copy()
    n = x.size
    wz = np.empty(nz)
    wdx = np.empty(n)
    if not _record(rhs, wz, wdx, 0, T[0], x, U[0], P, I, nout, usrc, ugain,
                   og, Om, Yc, Xc, keep_x):
        _note_trip(trip, T[0], x, U[0])
        return OUTPUT_TRIPPED, T[0]
    xs = np.empty(n)
    K = np.empty((4, n))
    for i in range(T.size - 1):
        m = msub[i]
        h = (T[i + 1] - T[i]) / m
        u = U[i]
        for s in range(m):
            t = T[i] + s * h
            for q in range(4):
                # the stage's derivative straight into K[q] (no copy)
                tq = t if q == 0 else _stage(q, t, h, x, K, xs)
                xq = x if q == 0 else xs
                ok = _call(rhs, tq, xq, u, P, I, 1, wz, K[q])
                if not ok:
                    _note_trip(trip, tq, xq, u)    # the stage that tripped
                    return TRIPPED, t
            for j in range(n):
                xs[j] = x[j] + (h / 6) * (K[0, j] + 2 * K[1, j]
                                          + 2 * K[2, j] + K[3, j])
            if not _finite(xs):
                _note_trip(trip, t + h, xs, u)
                return NONFINITE_STATE, t
            x, xs = xs, x               # the new state (no copy)
        if not _record(rhs, wz, wdx, i + 1, T[i + 1], x, U[i + 1], P, I,
                       nout, usrc, ugain, og, Om, Yc, Xc, keep_x):
            _note_trip(trip, T[i + 1], x, U[i + 1])
            return OUTPUT_TRIPPED, T[i + 1]
    return FINISHED, T[T.size - 1]


@_jit
def rk4_batch(rhs, nz, c0, c1, T, U, X0, Pm, I, msub, nout, usrc, ugain, og,
              Om, Y, Xs, keep_x, code, t_fail, trip):
    """Cases c0..c1-1 of a batch, each integrated alone (without the GIL:
    the caller runs slices of the cases on threads).

    Parameters
    ----------
    c0, c1 : int
        The slice of cases.
    T : float64[nt]
        Output times [s]; inputs U[c, k] are held over [T[k], T[k+1]).
    U : float64[N, nt, ninputs] or [1, nt, ninputs]
        Inputs per case, or one row that every case has.
    X0 : float64[N, nstates]
    Pm : float64[N, nP]
        Each case's parameter vector of ``evaluate``.
    I : int64[:]
    msub : int64[nt - 1]
        RK4 steps per output interval.
    nout : int
        Number of block outputs in ``evaluate``'s signal vector.
    usrc, ugain : int64[:], float64[:]
        Gathers of the block inputs (the system outputs may read them).
    og : int64[nrec]
        Recorded outputs as a gather from [block outputs; block inputs],
        or empty to use `Om` (float64[nrec, nfull]).
    Y : float64[N, nrec, nt]
        Recorded outputs (filled; the caller passes NaN).
    Xs : float64[N, nstates, nt] or [N, 0, 0]
        States, when `keep_x`.
    code, t_fail : int64[N], float64[N]
        Per case: result code and time of the failure [s].
    trip : float64[N, 1 + nstates + ninputs]
        Per failed case: [t, x, u] of what failed.
    """
    for c in range(c0, c1):
        code[c], t_fail[c] = _rk4_case(rhs, nz, T,
                                       U[c if U.shape[0] > 1 else 0],
                                       X0[c], Pm[c], I,
                                       msub, nout, usrc, ugain, og, Om, Y[c],
                                       Xs[c], keep_x, trip[c])


# -- batches in lockstep: every case of a slice in one call ------------------
@_jit
def _record_lockstep(rhs, B, z, dx, ok, alive, k, t, x, u, P, Pc, I, nout,
                     usrc, ugain, og, Om, full, Y, Xs, keep_x, c0, code,
                     t_fail, trip):
    """:func:`_record` for the live cases of a lockstep slice; a case
    whose outputs trip a guard stops there (OUTPUT_TRIPPED); the arrays
    have the slice's width, its first B columns the cases c0...c0+B-1."""
    rhs(t, x.shape[1], x.ctypes, u.ctypes, P.ctypes, Pc.ctypes, I.ctypes, 0,
        z.ctypes, dx.ctypes, ok.ctypes)
    for j in range(nout):
        full[j] = z[j]
    for j in range(usrc.size):
        for c in range(B):
            full[nout + j, c] = z[usrc[j], c] * ugain[j]
    for c in range(B):
        if not alive[c]:
            continue
        if not ok[c]:
            alive[c] = 0
            code[c0 + c] = OUTPUT_TRIPPED
            t_fail[c0 + c] = t
            _note_trip(trip[c0 + c], t, x[:, c], u[:, c])
            continue
        _store_outputs(full[:, c], og, Om, Y[c0 + c], k)
        if keep_x:
            Xs[c0 + c, :, k] = x[:, c]


@_jit
def rk4_lockstep(rhs, nz, W, c0, c1, T, U, X0, Pm, P, I, msub, nout, usrc,
                 ugain, og, Om, Y, Xs, keep_x, code, t_fail, trip):
    """Cases c0..c1-1 of a batch integrated together: each stage of every
    case in one call of the lockstep right-hand side `rhs`
    (:data:`EVALUATE_BATCH`), whose arrays hold the cases on their last
    axis, so the blocks' elementwise equations run over the cases in
    vector loops. `rhs` takes slices of `W` cases exactly (its source
    fixes the width, so that its loops vectorize): c1 - c0 <= W, and the
    columns after the slice's cases run copies of case c0, which nothing
    reads. The arithmetic of each case is the one of :func:`rk4_batch`
    (the same stages, hold, records and failure rules, the same numbers);
    a case that fails stops being recorded, and the slice ends when none
    is left. Arguments as :func:`rk4_batch`, with `P` the parameters
    shared by the cases (``Pm[c0]``: the generated code reads the ones
    that may differ per case from ``Pm``).
    """
    B = c1 - c0
    if B > W:
        raise ValueError("rk4_lockstep: more cases than the slice width")
    n, m, nP = X0.shape[1], U.shape[2], Pm.shape[1]
    # the case of each column (the padding: case c0), and its row of U
    of = np.full(W, c0, np.int64)
    for c in range(B):
        of[c] = c0 + c
    ur = of.copy() if U.shape[0] > 1 else np.zeros(W, np.int64)
    x = np.empty((n, W))
    Pc = np.empty((nP, W))
    u = np.empty((m, W))
    for c in range(W):
        x[:, c] = X0[of[c]]
        Pc[:, c] = Pm[of[c]]
        u[:, c] = U[ur[c], 0]
    z = np.empty((nz, W))
    dx = np.empty((n, W))
    xs = np.empty((n, W))
    K = np.empty((4, n, W))
    full = np.empty((nout + usrc.size, W))
    ok = np.ones(W, np.int64)
    alive = np.ones(B, np.int64)
    _record_lockstep(rhs, B, z, dx, ok, alive, 0, T[0], x, u, P, Pc, I,
                     nout, usrc, ugain, og, Om, full, Y, Xs, keep_x, c0,
                     code, t_fail, trip)
    live = 0
    for c in range(B):
        live += alive[c]
    for i in range(T.size - 1):
        if live == 0:
            return
        msteps = msub[i]
        h = (T[i + 1] - T[i]) / msteps
        for s in range(msteps):
            t = T[i] + s * h
            for q in range(4):
                # the stage's derivatives straight into K[q] (no copy)
                tq = t if q == 0 else _stage(q, t, h, x, K, xs)
                xq = x if q == 0 else xs
                rhs(tq, W, xq.ctypes, u.ctypes, P.ctypes, Pc.ctypes,
                    I.ctypes, 1, z.ctypes, K[q].ctypes, ok.ctypes)
                for c in range(B):
                    if alive[c] and not ok[c]:
                        alive[c] = 0
                        live -= 1
                        code[c0 + c] = TRIPPED
                        t_fail[c0 + c] = t
                        # the stage that tripped
                        _note_trip(trip[c0 + c], tq, xq[:, c], u[:, c])
            for j in range(n):
                for c in range(W):
                    xs[j, c] = x[j, c] + (h / 6) * (
                        K[0, j, c] + 2 * K[1, j, c] + 2 * K[2, j, c]
                        + K[3, j, c])
            for c in range(B):
                if alive[c] and not _finite(xs[:, c]):
                    alive[c] = 0
                    live -= 1
                    code[c0 + c] = NONFINITE_STATE
                    t_fail[c0 + c] = t
                    _note_trip(trip[c0 + c], t + h, xs[:, c], u[:, c])
            x, xs = xs, x               # the new states (no copy)
        for c in range(W):
            u[:, c] = U[ur[c], i + 1]
        _record_lockstep(rhs, B, z, dx, ok, alive, i + 1, T[i + 1], x, u,
                         P, Pc, I, nout, usrc, ugain, og, Om, full, Y, Xs,
                         keep_x, c0, code, t_fail, trip)
        live = 0
        for c in range(B):
            live += alive[c]
    for c in range(B):
        if alive[c]:
            code[c0 + c] = FINISHED
            t_fail[c0 + c] = T[T.size - 1]
