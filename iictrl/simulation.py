"""Guarded simulation of iictrl systems, with zero-order-hold inputs.

`control.input_output_response` interpolates inputs linearly between the
time points. Sampled noise (the paper's Δ "held constant over each 1 ms
sample") is a zero-order hold: :func:`simulate` with ``hold='zoh'``
integrates each sample interval separately, so the solver never steps
across a discontinuity of the input.
"""

import numpy as np
import scipy.integrate as si
import control as ct

from .errors import NonFiniteSignalError, SimulationError

__all__ = ["simulate", "input_array"]

_METHODS = {"RK45": si.RK45, "DOP853": si.DOP853, "RK23": si.RK23,
            "Radau": si.Radau, "BDF": si.BDF, "LSODA": si.LSODA}


def input_array(sys, T, U=0.0):
    """Input samples as an array of shape (ninputs, len(T)).

    Parameters
    ----------
    sys : InputOutputSystem
        Gives the input names and count.
    T : ndarray
        Time points [s].
    U : float, array_like or dict, optional
        A scalar (all inputs, all times), an array of shape
        (ninputs, len(T)) or (ninputs,), or ``{input name: scalar or
        array over T}`` (missing inputs are 0).
    """
    n, nt = sys.ninputs, len(T)
    if isinstance(U, dict):
        unknown = set(U) - set(sys.input_labels)
        if unknown:
            raise ValueError(f"U: unknown input(s) {sorted(unknown)}; inputs "
                             f"are {sys.input_labels}")
        out = np.zeros((n, nt))
        for key, val in U.items():
            out[sys.input_labels.index(key)] = np.broadcast_to(
                np.asarray(val, float), (nt,))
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


def _check_finite(kind, labels, values, T, sysname):
    bad = ~np.isfinite(values)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise NonFiniteSignalError(
            f"simulation of '{sysname}': {kind} '{labels[row]}' is not "
            f"finite at t = {T[col]:.6g} s", t=float(T[col]), block=sysname,
            signal=labels[row])


def simulate(sys, T, U=0.0, X0=None, params=None, hold="linear",
             method="RK45", rtol=1e-8, atol=1e-10, max_step=np.inf):
    """Simulate a system and return its named time response.

    Parameters
    ----------
    sys : InputOutputSystem
        Continuous-time system (typically an iictrl closed loop).
    T : array_like
        Increasing time points [s]: where inputs are given and where the
        response is returned.
    U : float, array_like or dict, optional
        Inputs at `T`; see :func:`input_array`.
    X0 : array_like, optional
        Initial state (default :func:`~iictrl.wiring.initial_state`).
    params : dict, optional
        Parameter overrides, as in `control.input_output_response`.
    hold : {'linear', 'zoh'}, optional
        'linear' interpolates inputs between time points (python-control's
        convention; the run goes through `control.input_output_response`).
        'zoh' holds U[:, k] on [T[k], T[k+1]) and integrates each interval
        separately.
    method : str, optional
        `scipy.integrate` method name (default 'RK45').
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
        If a state, output or input is NaN or infinite; it names the time
        and the signal.
    SimulationError
        If the solver fails.
    """
    from .wiring import initial_state
    T = np.asarray(T, dtype=float)
    if T.ndim != 1 or len(T) < 2 or not (np.diff(T) > 0).all():
        raise ValueError("T must be a 1-D array of at least 2 strictly "
                         "increasing time points")
    if hold not in ("linear", "zoh"):
        raise ValueError(f"hold must be 'linear' or 'zoh', got {hold!r}")
    if method not in _METHODS:
        raise ValueError(f"method must be one of {sorted(_METHODS)}, got "
                         f"{method!r}")
    Uarr = input_array(sys, T, U)
    _check_finite("input", sys.input_labels, Uarr, T, sys.name)
    x0 = initial_state(sys) if X0 is None else np.asarray(X0, float)
    if x0.shape != (sys.nstates,):
        raise ValueError(f"X0 must have {sys.nstates} entries, got "
                         f"{x0.shape}")
    _check_finite("initial state", sys.state_labels, x0[:, None], T[:1],
                  sys.name)

    if hold == "linear":
        resp = ct.input_output_response(
            sys, T, Uarr, x0, params=params, return_states=True,
            solve_ivp_kwargs=dict(method=method, rtol=rtol, atol=atol,
                                  max_step=max_step))
        X, Y = resp.states, resp.outputs
        X = X.reshape(sys.nstates, -1)
        Y = np.asarray(Y).reshape(sys.noutputs, -1)
    else:
        sys._update_params(params)
        X = np.empty((sys.nstates, len(T)))
        X[:, 0] = x0
        solver_cls = _METHODS[method]
        h = None
        x = x0
        for k in range(len(T) - 1):
            u = Uarr[:, k]

            def rhs(t, xx, u=u):
                return sys._rhs(t, xx, u)

            span = T[k + 1] - T[k]
            solver = solver_cls(rhs, T[k], x, T[k + 1], rtol=rtol, atol=atol,
                                max_step=max_step,
                                first_step=None if h is None else min(h, span))
            while solver.status == "running":
                msg = solver.step()
                if solver.status == "failed":
                    raise SimulationError(
                        f"simulation of '{sys.name}': solver failed at "
                        f"t = {solver.t:.6g} s: {msg}", t=solver.t,
                        block=sys.name)
            x = solver.y
            # carry the step size over to the next interval (skips the
            # initial-step search; only explicit RK solvers expose it)
            h = getattr(solver, "h_abs", None) or None
            if not np.isfinite(x).all():
                _check_finite("state", sys.state_labels, x[:, None],
                              T[k + 1:k + 2], sys.name)
            X[:, k + 1] = x
        Y = np.empty((sys.noutputs, len(T)))
        for k in range(len(T)):
            Y[:, k] = sys._out(T[k], X[:, k], Uarr[:, k])
    _check_finite("state", sys.state_labels, X, T, sys.name)
    _check_finite("output", sys.output_labels, Y, T, sys.name)
    return ct.TimeResponseData(
        T, Y, X, Uarr, issiso=False, output_labels=sys.output_labels,
        state_labels=sys.state_labels, input_labels=sys.input_labels,
        title=f"Simulation of {sys.name} (hold={hold})", sysname=sys.name,
        return_x=True)
