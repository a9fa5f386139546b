"""The compiled integrators of the numba backend (iictrl.backends.integrators).

The integrators take the right-hand side as a C function pointer, so they
are checked here directly with small right-hand sides written as numba
cfuncs, against `scipy.integrate.RK45` on the same equations: the same
steps (equal counts of evaluations and accepted steps) and the same states
to rounding on smooth problems, and the guard rules of ``iictrl.simulate``.
Whole runs of the generated loops are checked in ``test_fused.py``.
"""

import numpy as np
import pytest
import scipy.integrate as si
import control as ct

pytest.importorskip("numba")

from numba import carray, cfunc                             # noqa: E402

import iictrl                                               # noqa: E402
from iictrl.backends import integrators as _integrators                             # noqa: E402


def _pendulum_dx(x, u):
    """A damped pendulum driven by u [rad/s²]."""
    return np.array([x[1], -0.3 * x[1] - np.sin(x[0]) + u[0]])


@cfunc(_integrators.EVALUATE)
def pendulum(t, xp, up, Pp, Ip, want_dx, zp, dxp):
    x, u = carray(xp, 2), carray(up, 1)
    dx = carray(dxp, 2)
    dx[0] = x[1]
    dx[1] = -0.3 * x[1] - np.sin(x[0]) + u[0]
    return 1


@cfunc(_integrators.EVALUATE)
def guarded_decay(t, xp, up, Pp, Ip, want_dx, zp, dxp):
    """x' = −rate·x (rate 0: x' = −1), P = [g_min, rate, trips]; the guard
    trips (returns 0) when x < g_min, as a controller's ĝ guard does, and
    counts the trips in P[2]."""
    x, P = carray(xp, 1), carray(Pp, 3)
    dx = carray(dxp, 1)
    dx[0] = -P[1] * x[0] if P[1] != 0 else -1.0
    if x[0] < P[0]:
        P[2] += 1
        return 0
    return 1


@cfunc(_integrators.EVALUATE)
def blow_up(t, xp, up, Pp, Ip, want_dx, zp, dxp):
    x, dx = carray(xp, 1), carray(dxp, 1)
    dx[0] = x[0] * x[0]
    return 1 if np.isfinite(dx[0]) else 0


def _run(rhs, T, U, linear, x0, P=(), rtol=1e-8, atol=1e-10,
         max_step=np.inf):
    X = np.full((len(T), len(x0)), np.nan)
    trip = np.full(1 + len(x0) + U.shape[1], np.nan)
    stats = np.zeros(3, np.int64)
    code, t = _integrators.rk45_run(
        rhs, len(x0), T, np.ascontiguousarray(U), linear,
        np.asarray(x0, float), rtol, atol, max_step,
        np.asarray(P, float), np.zeros(0, np.int64), X, trip, stats)
    return code, t, X, trip, dict(zip(_integrators.STATS, stats.tolist()))


def test_the_tableau_is_dormand_prince():
    """Order conditions of the 5th-order weights up to order 5 and of the
    4th-order (embedded) ones up to order 4, row sums = nodes, and the
    dense output reproducing the step's end (x = 1)."""
    A, B, C = _integrators._A, _integrators._B, _integrators._C
    np.testing.assert_allclose(A.sum(axis=1), C, atol=1e-15)
    B4 = np.append(B, 0.0) - _integrators._E
    Cf = np.append(C, 1.0)
    for q in range(1, 6):                       # Σ b_i c_i^(q−1) = 1/q
        assert B @ C ** (q - 1) == pytest.approx(1 / q, abs=1e-14)
    for q in range(1, 5):
        assert B4 @ Cf ** (q - 1) == pytest.approx(1 / q, abs=1e-14)
    assert B @ (A @ C[:5]) == pytest.approx(1 / 6, abs=1e-14)
    assert B @ (A @ C[:5] ** 2) == pytest.approx(1 / 12, abs=1e-14)
    np.testing.assert_allclose(_integrators._D.sum(axis=1), np.append(B, 0.0),
                               atol=1e-14)


@pytest.mark.parametrize("rtol", [1e-6, 1e-9])
def test_one_run_takes_scipys_steps(rtol):
    """Inputs interpolated linearly (constant here, a smooth problem):
    the same number of evaluations and steps as scipy's RK45, the same
    states at the output times to rounding."""
    T = np.linspace(0, 30, 121)
    U = np.full((len(T), 1), 0.4)
    code, t, X, _, stats = _run(pendulum, T, U, True, [1.0, 0.0], rtol=rtol,
                                atol=rtol * 1e-2)
    assert code == _integrators.FINISHED and t == 30.0

    def f(t, x):
        return _pendulum_dx(x, [0.4])
    ref = si.solve_ivp(f, (0, 30), [1.0, 0.0], t_eval=T, rtol=rtol,
                       atol=rtol * 1e-2)
    solver = si.RK45(f, 0, [1.0, 0.0], 30, rtol=rtol, atol=rtol * 1e-2)
    steps = 0
    while solver.status == "running":
        solver.step()
        steps += 1
    assert stats["nfev"] == ref.nfev
    assert stats["accepted"] == steps
    np.testing.assert_allclose(X, ref.y.T, rtol=0, atol=1e-12)


def test_the_zero_order_hold_matches_simulate():
    """Inputs held over each interval, one solver run per interval with
    the step size carried over: iictrl.simulate(hold='zoh') with scipy's
    RK45 on the same system gives the same states to rounding."""
    rng = np.random.default_rng(3)
    T = np.linspace(0, 5, 51)
    U = rng.uniform(-1, 1, (len(T), 1))
    code, _, X, _, stats = _run(pendulum, T, U, False, [0.5, 0.0])
    assert code == _integrators.FINISHED

    def upd(t, x, u, params):
        return _pendulum_dx(x, u)
    sys = ct.nlsys(upd, None, inputs="u", states=2, outputs=2,
                   name="pendulum")
    ref = iictrl.simulate(sys, T, U.T, [0.5, 0.0], hold="zoh",
                          rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(X, ref.states.T, rtol=0, atol=1e-12)
    assert stats["accepted"] >= len(T) - 1


def test_a_trip_inside_trial_steps_does_not_stop_the_run():
    """x' = −x never reaches 0, but far below atol the error control
    tries stages with x < 0: they are rejected, not raised."""
    P = np.array([0.0, 1.0, 0.0])
    T = np.linspace(0, 200, 401)
    code, _, X, _, _ = _run(guarded_decay, T, np.zeros((len(T), 0)), True,
                            [1.0], P)
    assert code == _integrators.FINISHED and P[2] >= 1
    assert np.all(X[:, 0] > 0)
    np.testing.assert_allclose(X[:, 0], np.exp(-T), rtol=0, atol=1e-7)


@pytest.mark.parametrize("linear", [True, False])
def test_a_trip_the_solution_reaches_stops_there(linear):
    """x' = −1 from 1 reaches x < 0.1 at t = 0.9 s: the run stops with
    the guard's code, the trip buffer holds a time within 1e-6 s of 0.9
    and a state at the guard, and the rows after it stay NaN."""
    T = np.linspace(0, 2, 21)
    code, _, X, trip, _ = _run(guarded_decay, T, np.zeros((len(T), 0)),
                               linear, [1.0], [0.1, 0.0, 0.0])
    assert code == _integrators.TRIPPED
    assert trip[0] == pytest.approx(0.9, abs=1e-6)
    assert trip[1] < 0.1 and trip[1] == pytest.approx(0.1, abs=1e-6)
    done = np.isfinite(X[:, 0])
    assert np.all(X[done, 0] >= 0.1) and np.all(T[done] <= 0.9)
    assert done.sum() >= 9 and np.all(np.isnan(X[T > trip[0]]))


@pytest.mark.parametrize("linear", [True, False])
def test_a_trip_at_the_start_stops_at_once(linear):
    T = np.linspace(0, 1, 11)
    code, t, X, trip, _ = _run(guarded_decay, T, np.zeros((len(T), 0)),
                               linear, [0.05], [0.1, 0.0, 0.0])
    assert code == _integrators.TRIPPED and t == 0.0 and trip[0] == 0.0
    assert np.all(np.isnan(X[1:]))


def test_a_blow_up_stops_the_run():
    """x' = x² from 1 blows up at t = 1 s: the solver cannot pass it; the
    run stops there with a code, never with a finite wrong answer."""
    T = np.linspace(0, 2, 21)
    code, t, X, _, _ = _run(blow_up, T, np.zeros((len(T), 0)), True, [1.0])
    assert code in (_integrators.TRIPPED, _integrators.NONFINITE_STATE,
                    _integrators.STEP_TOO_SMALL)
    assert 0.99 < t < 1.0 + 1e-6         # the blow-up time, to accuracy
    done = np.isfinite(X[:, 0]) & (T < 1)
    assert done.sum() == 10
    np.testing.assert_allclose(X[done, 0], 1 / (1 - T[done]), rtol=1e-6)
