"""Guarded simulation of iictrl systems, with zero-order-hold inputs.

`control.input_output_response` interpolates inputs linearly between the
time points. Sampled noise (the paper's Δ "held constant over each 1 ms
sample") is a zero-order hold: :func:`simulate` with ``hold='zoh'``
integrates each sample interval separately, so the solver never steps
across a discontinuity of the input.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from numpy.typing import ArrayLike
import scipy.integrate as si
import control as ct

from .backends.ordered import check_params
from ._limits import adaptive_steps
from .errors import NonFiniteSignalError, SimulationError
from .wiring import initial_state

__all__ = ["simulate", "input_array", "complete_inputs"]

_METHODS = {"RK45": si.RK45, "DOP853": si.DOP853, "RK23": si.RK23,
            "Radau": si.Radau, "BDF": si.BDF, "LSODA": si.LSODA}


def input_array(sys, T, U=None):
    """Input samples as an array of shape (ninputs, len(T)).

    Parameters
    ----------
    sys : InputOutputSystem
        Gives the input names and count.
    T : ndarray
        Time points [s].
    U : float, array_like, dict or None, optional
        A scalar (all inputs, all times), an array of shape
        (ninputs, len(T)) or (ninputs,), or ``{input name: scalar or
        array over T}``. An input left out of the dict (or every input,
        for None) takes the default its loop declares
        (``closed_loop(..., defaults=...)``); an input without one is an
        error, so that no input is silently 0.
    """
    n, nt = sys.ninputs, len(T)
    if U is None or isinstance(U, dict):
        U = complete_inputs(sys, U)
        out = np.empty((n, nt))
        for k, key in enumerate(sys.input_labels):
            val = U[key]
            try:
                out[k] = np.broadcast_to(np.asarray(val, float), (nt,))
            except ValueError:
                raise ValueError(f"U[{key!r}] must be a scalar or have "
                                 f"{nt} samples (one per time point), got "
                                 f"shape {np.shape(val)}") from None
        return out
    arr = np.asarray(U, dtype=float)
    if arr.ndim == 0:
        return np.full((n, nt), float(arr))
    if arr.shape == (n,):
        return np.repeat(arr[:, None], nt, axis=1)
    if n == 1 and arr.shape == (nt,):
        return arr[None, :].copy()
    if arr.shape != (n, nt):
        raise ValueError(f"U must have shape ({n}, {nt}) (inputs x time), "
                         f"got {arr.shape}")
    return arr


def complete_inputs(sys, U=None):
    """``{input: value}`` for every input of `sys`: `U` (a dict or None)
    with the inputs it leaves out filled from the defaults the loop
    declares (``closed_loop(..., defaults=...)``).

    Raises
    ------
    ValueError
        `U` names an input `sys` does not have, or leaves out one that
        declares no default (no input is silently 0).
    """
    from .wiring import input_defaults
    U = {} if U is None else U
    unknown = set(U) - set(sys.input_labels)
    if unknown:
        raise ValueError(f"U: unknown input(s) {sorted(unknown)}; inputs "
                         f"are {sys.input_labels}")
    defaults = input_defaults(sys)
    missing = [s for s in sys.input_labels
               if s not in U and s not in defaults]
    if missing:
        raise ValueError(f"U: no value for input(s) {missing} (they "
                         f"declare no default); give them in U, e.g. "
                         f"U={{{missing[0]!r}: 0.0, ...}}")
    return {key: U[key] if key in U else defaults[key]
            for key in sys.input_labels}


def _check_finite(kind, labels, values, T, sysname):
    bad = ~np.isfinite(values)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise NonFiniteSignalError(
            f"simulation of '{sysname}': {kind} '{labels[row]}' is not "
            f"finite at t = {T[col]:.6g} s", t=float(T[col]), block=sysname,
            signal=labels[row])


def simulate(sys: ct.InputOutputSystem, T: ArrayLike,
             U: Mapping | ArrayLike | None = None,
             X0: Mapping | ArrayLike | None = None,
             params: Mapping | None = None, hold: str = "linear",
             method: str = "RK45", rtol: float = 1e-8, atol: float = 1e-10,
             max_step: float = np.inf) -> ct.TimeResponseData:
    """Simulate a system and return its named time response.

    Parameters
    ----------
    sys : InputOutputSystem
        Continuous-time system (typically an iictrl closed loop).
    T : array_like
        Increasing time points [s]: where inputs are given and where the
        response is returned.
    U : float, array_like, dict or None, optional
        Inputs at `T`; see :func:`input_array` (an input left out must
        have a declared default).
    X0 : array_like, optional
        Initial state (default :func:`~iictrl.wiring.initial_state`).
    params : dict, optional
        Parameter overrides ``{name: value}``, as in
        `control.input_output_response`; every name must be a parameter
        of a block and every value pass that block's checks (ValueError
        otherwise, listing the valid names).
    hold : {'linear', 'zoh'}, optional
        'linear' interpolates inputs between time points, as
        `control.input_output_response` does, in one solver run. 'zoh'
        holds U[:, k] on [T[k], T[k+1]) and integrates each interval
        separately.
    method : str, optional
        `scipy.integrate` method name (default 'RK45'). On a system compiled
        with ``backend='numba'``, 'RK45' runs in compiled code
        (:mod:`iictrl.backends.integrators`: scipy's RK45 steps, dense output
        and the guard rules below); the other methods step with scipy.
    rtol, atol : float, optional
        Solver tolerances (default 1e-8, 1e-10).
    max_step : float, optional
        Largest solver step [s] (default inf).

    Returns
    -------
    TimeResponseData
        Outputs, states and inputs at `T`, with the system's signal names.

    Raises
    ------
    NonFiniteSignalError
        If a state, state derivative, output or input is NaN or infinite;
        it names the time and the signal (blocks of iictrl raise it
        themselves, naming the block).
    VanishingEffectivenessError
        If a controller's ``|ĝ_i|`` falls below its guard.

        Guards judge the solution, not the solver's trials: a guard that
        trips only inside a step the solver then rejects (the stages of an
        explicit Runge-Kutta step, a predictor) makes the solver shorten
        the step; the error is raised when the solver cannot step past the
        trip, i.e. where the trajectory itself reaches it.
    SimulationError
        If the solver fails. Every error raised during the run carries the
        run up to the last output time before the failure as its
        ``response`` attribute (a TimeResponseData; outputs that cannot be
        evaluated there are NaN).

    Examples
    --------
    The Fig. 3 noise case for one second, Δ held over 1 ms samples:

    >>> import numpy as np, iictrl
    >>> from iictrl.studies.mds import mds_closed_loop, mds_noise
    >>> loop = mds_closed_loop('sigma')
    >>> T, Delta = mds_noise(seed=0, horizon=0.1)
    >>> resp = iictrl.simulate(loop, T, {'r': 1.0, 'Delta': Delta},
    ...                        hold='zoh')
    >>> resp.outputs['x1'].shape
    (101,)
    """
    T = np.asarray(T, dtype=float)
    if T.ndim != 1 or len(T) < 2 or not (np.diff(T) > 0).all():
        raise ValueError("T must be a 1-D array of at least 2 strictly "
                         "increasing time points")
    if hold not in ("linear", "zoh"):
        raise ValueError(f"hold must be 'linear' or 'zoh', got {hold!r}")
    if method not in _METHODS:
        raise ValueError(f"method must be one of {sorted(_METHODS)}, got "
                         f"{method!r}")
    try:
        max_step = float(max_step)
    except (TypeError, ValueError):
        raise TypeError(f"max_step must be a number [s], got "
                        f"{max_step!r}") from None
    adaptive_steps(T, max_step)
    Uarr = input_array(sys, T, U)
    _check_finite("input", sys.input_labels, Uarr, T, sys.name)
    # a CompiledSystem (iictrl.backends.compiled) keeps its source in .system
    x0 = initial_state(getattr(sys, "system", sys)) if X0 is None else \
        np.asarray(X0, float)
    if x0.shape != (sys.nstates,):
        raise ValueError(f"X0 must have {sys.nstates} entries, got "
                         f"{x0.shape}")
    _check_finite("initial state", sys.state_labels, x0[:, None], T[:1],
                  sys.name)

    if not hasattr(sys, "blocks"):       # a CompiledSystem checks its own
        check_params(getattr(sys, "syslist", None) or [sys], params)
    sys._update_params(params)
    labels = sys.state_labels

    def guarded(t, x, u):
        dx = sys._rhs(t, x, u)
        if not np.isfinite(dx).all():
            bad = labels[int(np.flatnonzero(~np.isfinite(dx))[0])]
            raise NonFiniteSignalError(
                f"simulation of '{sys.name}': derivative of state '{bad}' "
                f"is not finite at t = {t:.6g} s", t=float(t),
                block=sys.name, signal=bad)
        return dx

    X = np.full((sys.nstates, len(T)), np.nan)
    X[:, 0] = x0
    # the numba backend integrates RK45 in compiled code
    compiled_run = getattr(sys, "_run_rk45", None) if method == "RK45" \
        else None
    try:
        if compiled_run is not None:
            compiled_run(T, Uarr, X, hold, rtol, atol, max_step)
        else:
            _run(sys, guarded, T, Uarr, X, hold, method, rtol, atol,
                 max_step)
    except SimulationError as exc:
        # keep the run up to the last output time reached, with the error
        k = int(np.max(np.flatnonzero(np.isfinite(X).all(axis=0)))) + 1
        exc.response = _response(sys, T[:k], X[:, :k], Uarr[:, :k], hold,
                                 partial=True)
        raise
    _check_finite("state", sys.state_labels, X, T, sys.name)
    resp = _response(sys, T, X, Uarr, hold)
    _check_finite("output", sys.output_labels, resp.outputs, T, sys.name)
    return resp


def _response(sys, T, X, Uarr, hold, partial=False):
    """TimeResponseData of a (possibly partial) run."""
    Y = np.empty((sys.noutputs, len(T)))
    with np.errstate(all="ignore"):
        for k in range(len(T)):
            try:
                Y[:, k] = sys._out(T[k], X[:, k], Uarr[:, k])
            except SimulationError:
                if not partial:
                    raise
                Y[:, k] = np.nan
    what = " (partial: stopped by an error)" if partial else ""
    return ct.TimeResponseData(
        T, Y, X, Uarr, issiso=False, output_labels=sys.output_labels,
        state_labels=sys.state_labels, input_labels=sys.input_labels,
        title=f"Simulation of {sys.name} (hold={hold}){what}",
        sysname=sys.name, return_x=True)


def _run(sys, guarded, T, Uarr, X, hold, method, rtol, atol, max_step):
    """Integrate into X (columns filled as the run goes)."""
    if hold == "linear":
        # one solver run; inputs interpolated linearly between samples
        # (python-control's convention)
        Tl, Ut, last = T.tolist(), np.ascontiguousarray(Uarr.T), [1]

        def ufun(t):
            # k: the smallest index with T[k] >= t, clamped to [1, n − 1]
            # (searchsorted's); the solver moves forward, so the interval
            # of the previous call is tried first
            k = last[0]
            if not Tl[k - 1] < t <= Tl[k]:
                k = min(max(int(np.searchsorted(T, t, side="left")), 1),
                        len(T) - 1)
                last[0] = k
            a = (t - Tl[k - 1]) / (Tl[k] - Tl[k - 1])
            return Ut[k - 1] * (1 - a) + Ut[k] * a
        _integrate(lambda t, x: guarded(t, x, ufun(t)), T, X[:, 0].copy(),
                   _METHODS[method], rtol, atol, max_step, sys.name, out=X)
    else:
        # one solver run per hold interval: no step across a discontinuity
        h = None
        for k in range(len(T) - 1):
            u = Uarr[:, k]
            seg, h = _integrate(lambda t, x, u=u: guarded(t, x, u),
                                T[k:k + 2], X[:, k], _METHODS[method], rtol,
                                atol, max_step, sys.name, first_step=h,
                                return_step=True)
            X[:, k + 1] = seg[:, -1]


#: Explicit Runge-Kutta methods: scipy rejects a step whose error estimate
#: is not finite, so a guard that trips inside a trial step only shrinks it.
_EXPLICIT = (si.RK45, si.DOP853, si.RK23)


def _integrate(fun, T, x0, solver_cls, rtol, atol, max_step, name,
               first_step=None, return_step=False, out=None):
    """States at the times T (first = start) from one solver run (into
    `out` when given, column by column as the solver passes them).

    A guard (a :class:`~iictrl.errors.SimulationError` raised by `fun`)
    stops the run only where the solution itself trips it. A solver
    evaluates `fun` at trial states too (the stages of a step that its
    error control will reject, a predictor): a trip there is not the
    system's. Explicit Runge-Kutta methods see a non-finite derivative and
    reject the step; LSODA, BDF and Radau restart from the last accepted
    state. Either way the following steps are bounded to a quarter of the
    way to the trip (lifted once the solver has gone 64 bounds further
    without another trip), so that the solver cannot step over a thin
    guard band such as ``|ĝ|`` < g_min while ĝ changes sign. The trip is
    raised when the bound falls to the spacing of floating-point numbers
    at t (or the solver fails on it): the trajectory reaches the guard
    there.
    """
    span = T[-1] - T[0]
    explicit = solver_cls in _EXPLICIT
    trips = []                  # the trips of the current step attempt

    def rhs(t, x):
        # explicit methods: a trip inside a trial stage gives a non-finite
        # derivative, which makes the solver reject the step
        if not np.isfinite(x).all():         # a stage after a tripped one
            return np.full(len(x), np.nan)
        try:
            return fun(t, x)
        except SimulationError as exc:
            trips.append(exc)
            return np.full(len(x), np.nan)

    def start(t0, y0, bound, h0):
        trips.clear()
        solver = solver_cls(rhs if explicit else fun, t0, y0, T[-1],
                            rtol=rtol, atol=atol, max_step=bound,
                            first_step=None if h0 is None
                            else min(h0, T[-1] - t0))
        if explicit and not np.isfinite(solver.f).all():
            # the first evaluation is at the accepted start state: a trip
            # there is the solution's
            if trips:
                raise trips[0]
            raise NonFiniteSignalError(
                f"simulation of '{name}': the state is not finite at "
                f"t = {t0:.6g} s", t=float(t0), block=name)
        return solver

    solver = start(T[0], x0, max_step,
                   None if first_step is None else min(first_step, span))
    bound, lift_at = max_step, None

    def tighten(t_from, exc):
        # bound the steps to a quarter of the way to the trip, so that
        # the solver approaches it in small steps and cannot step over
        # the guard's band; a bound at the spacing of floating-point
        # numbers means the solution itself reaches the guard
        reach = (exc.t if exc.t is not None and exc.t > t_from
                 else t_from + min(bound, span))
        new = min(bound, 0.25 * (reach - t_from))
        if new <= 64 * np.spacing(max(abs(t_from), 1.0)):
            raise exc
        return new

    X = np.empty((len(x0), len(T))) if out is None else out
    X[:, 0] = x0
    k = 1
    while k < len(T):
        trips.clear()
        t_from = solver.t
        try:
            msg = solver.step()
        except SimulationError as exc:
            # LSODA, BDF, Radau: a trip while the solver tried its next
            # step; restart from the last accepted state
            bound = tighten(t_from, exc)
            solver = start(t_from, solver.y.copy(), bound, bound)
            lift_at = t_from + 64 * bound
            continue
        if trips and solver.status != "failed":
            # explicit: the step was taken after trial stages tripped
            bound = tighten(t_from, trips[-1])
            solver.max_step = bound
            lift_at = solver.t + 64 * bound
        if solver.status == "failed":
            if trips:
                raise trips[-1]
            raise SimulationError(
                f"simulation of '{name}': the solver failed at t = "
                f"{solver.t:.6g} s: {msg}", t=float(solver.t), block=name)
        if not np.isfinite(solver.y).all():
            raise NonFiniteSignalError(
                f"simulation of '{name}': the state is not finite at t = "
                f"{solver.t:.6g} s", t=float(solver.t), block=name)
        # dense output for the requested times inside this step
        j = k
        while j < len(T) and T[j] <= solver.t:
            j += 1
        if j > k:
            if T[j - 1] == solver.t and j - k == 1:
                X[:, k] = solver.y
            else:
                dense = solver.dense_output()
                X[:, k:j] = dense(T[k:j]).reshape(len(x0), -1)
                if T[j - 1] == solver.t:
                    X[:, j - 1] = solver.y
            k = j
        if solver.status == "finished" and k < len(T):
            raise SimulationError(f"simulation of '{name}': solver stopped "
                                  f"at t = {solver.t:.6g} s before "
                                  f"t = {T[-1]:.6g} s", t=float(solver.t),
                                  block=name)
        if lift_at is not None and solver.t >= lift_at and k < len(T):
            # past the trouble: the caller's step bound again
            bound, lift_at = max_step, None
            if explicit:
                solver.max_step = max_step
            else:
                solver = start(solver.t, solver.y.copy(), max_step,
                               getattr(solver, "step_size", None))
    if return_step:
        # carry the step size over to the next interval (skips the
        # initial-step search; explicit RK solvers expose it)
        return X, getattr(solver, "h_abs", None) or None
    return X
