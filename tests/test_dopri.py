"""The compiled Dormand-Prince 5(4) of the numba backend (iictrl._dopri).

The integrator's functions are plain Python until a generated module
compiles them, so the algorithm is checked here in Python against
`scipy.integrate.RK45` on the same right-hand side: the same steps (equal
counts of evaluations and accepted steps) and the same states to rounding
on smooth problems, and the guard rules of ``iictrl.simulate``. Its
compiled form is checked on whole runs in ``test_fused.py``.
"""

import numpy as np
import pytest
import scipy.integrate as si
import control as ct

import iictrl
from iictrl import _dopri


def _pendulum(t, x, u, P, I, want_dx):
    """A damped pendulum driven by u [rad/s²], in the generated
    ``evaluate``'s form (z, dx, ok)."""
    dx = np.array([x[1], -0.3 * x[1] - np.sin(x[0]) + u[0]])
    return dx, dx, True


def _run(T, U, linear, x0, rtol=1e-8, atol=1e-10, max_step=np.inf):
    X = np.full((len(T), len(x0)), np.nan)
    trip = np.full(1 + len(x0) + U.shape[1], np.nan)
    stats = np.zeros(3, np.int64)
    code, t = _dopri.rk45_run(T, U, linear, np.asarray(x0, float), rtol,
                              atol, max_step, None, None, X, trip, stats)
    return code, t, X, trip, dict(zip(_dopri.STATS, stats.tolist()))


@pytest.fixture
def pendulum(monkeypatch):
    monkeypatch.setattr(_dopri, "evaluate", _pendulum)


def test_the_tableau_is_dormand_prince():
    """Order conditions of the 5th-order weights up to order 5 and of the
    4th-order (embedded) ones up to order 4, row sums = nodes, and the
    dense output reproducing the step's end (x = 1)."""
    A, B, C = _dopri._A, _dopri._B, _dopri._C
    np.testing.assert_allclose(A.sum(axis=1), C, atol=1e-15)
    B4 = np.append(B, 0.0) - _dopri._E
    Cf = np.append(C, 1.0)
    for q in range(1, 6):                       # Σ b_i c_i^(q−1) = 1/q
        assert B @ C ** (q - 1) == pytest.approx(1 / q, abs=1e-14)
    for q in range(1, 5):
        assert B4 @ Cf ** (q - 1) == pytest.approx(1 / q, abs=1e-14)
    assert B @ (A @ C[:5]) == pytest.approx(1 / 6, abs=1e-14)
    assert B @ (A @ C[:5] ** 2) == pytest.approx(1 / 12, abs=1e-14)
    np.testing.assert_allclose(_dopri._D.sum(axis=1), np.append(B, 0.0),
                               atol=1e-14)


@pytest.mark.parametrize("rtol", [1e-6, 1e-9])
def test_one_run_takes_scipys_steps(pendulum, rtol):
    """Inputs interpolated linearly (constant here, a smooth problem):
    the same number of evaluations and steps as scipy's RK45, the same
    states at the output times to rounding."""
    T = np.linspace(0, 30, 121)
    U = np.full((len(T), 1), 0.4)
    code, t, X, _, stats = _run(T, U, True, [1.0, 0.0], rtol, rtol * 1e-2)
    assert code == _dopri.FINISHED and t == 30.0

    def f(t, x):
        return _pendulum(t, x, [0.4], None, None, True)[1]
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


def test_the_zero_order_hold_matches_simulate(pendulum):
    """Inputs held over each interval, one solver run per interval with
    the step size carried over: iictrl.simulate(hold='zoh') with scipy's
    RK45 on the same system gives the same states to rounding."""
    rng = np.random.default_rng(3)
    T = np.linspace(0, 5, 51)
    U = rng.uniform(-1, 1, (len(T), 1))
    code, _, X, _, stats = _run(T, U, False, [0.5, 0.0])
    assert code == _dopri.FINISHED

    def upd(t, x, u, params):
        return _pendulum(t, x, u, None, None, True)[1]
    sys = ct.nlsys(upd, None, inputs="u", states=2, outputs=2,
                   name="pendulum")
    ref = iictrl.simulate(sys, T, U.T, [0.5, 0.0], hold="zoh",
                          rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(X, ref.states.T, rtol=0, atol=1e-12)
    assert stats["accepted"] >= len(T) - 1


def _guarded_decay(g_min, rate, trips):
    """x' = −rate·x (rate 0: x' = −1); the guard trips (ok = False) when
    x < g_min, as a controller's ĝ guard does; trips are counted."""
    def evaluate(t, x, u, P, I, want_dx):
        dx = -rate * x if rate else -np.ones(1)
        if x[0] < g_min:
            trips.append(float(t))
            return dx, dx, False
        return dx, dx, True
    return evaluate


def test_a_trip_inside_trial_steps_does_not_stop_the_run(monkeypatch):
    """x' = −x never reaches 0, but far below atol the error control
    tries stages with x < 0: they are rejected, not raised."""
    trips = []
    monkeypatch.setattr(_dopri, "evaluate", _guarded_decay(0.0, 1.0, trips))
    T = np.linspace(0, 200, 401)
    code, _, X, _, _ = _run(T, np.zeros((len(T), 0)), True, [1.0])
    assert code == _dopri.FINISHED and trips
    assert np.all(X[:, 0] > 0)
    np.testing.assert_allclose(X[:, 0], np.exp(-T), rtol=0, atol=1e-7)


@pytest.mark.parametrize("linear", [True, False])
def test_a_trip_the_solution_reaches_stops_there(monkeypatch, linear):
    """x' = −1 from 1 reaches x < 0.1 at t = 0.9 s: the run stops with
    the guard's code, the trip buffer holds a time within 1e-6 s of 0.9
    and a state at the guard, and the rows after it stay NaN."""
    monkeypatch.setattr(_dopri, "evaluate", _guarded_decay(0.1, 0.0, []))
    T = np.linspace(0, 2, 21)
    code, _, X, trip, _ = _run(T, np.zeros((len(T), 0)), linear, [1.0])
    assert code == _dopri.TRIPPED
    assert trip[0] == pytest.approx(0.9, abs=1e-6)
    assert trip[1] < 0.1 and trip[1] == pytest.approx(0.1, abs=1e-6)
    done = np.isfinite(X[:, 0])
    assert np.all(X[done, 0] >= 0.1) and np.all(T[done] <= 0.9)
    assert done.sum() >= 9 and np.all(np.isnan(X[T > trip[0]]))


@pytest.mark.parametrize("linear", [True, False])
def test_a_trip_at_the_start_stops_at_once(monkeypatch, linear):
    monkeypatch.setattr(_dopri, "evaluate", _guarded_decay(0.1, 0.0, []))
    T = np.linspace(0, 1, 11)
    code, t, X, trip, _ = _run(T, np.zeros((len(T), 0)), linear, [0.05])
    assert code == _dopri.TRIPPED and t == 0.0 and trip[0] == 0.0
    assert np.all(np.isnan(X[1:]))


def test_a_blow_up_is_a_nonfinite_state(monkeypatch):
    """x' = x² from 1 blows up at t = 1 s: the solver cannot pass it; the
    run stops there with a code, never with a finite wrong answer."""
    def evaluate(t, x, u, P, I, want_dx):
        dx = x * x
        return dx, dx, True
    monkeypatch.setattr(_dopri, "evaluate", evaluate)
    T = np.linspace(0, 2, 21)
    with np.errstate(over="ignore", invalid="ignore"):
        code, t, X, _, _ = _run(T, np.zeros((len(T), 0)), True, [1.0])
    assert code in (_dopri.NONFINITE_STATE, _dopri.STEP_TOO_SMALL)
    assert 0.99 < t < 1.0 + 1e-6         # the blow-up time, to accuracy
    done = np.isfinite(X[:, 0]) & (T < 1)
    assert done.sum() == 10
    np.testing.assert_allclose(X[done, 0], 1 / (1 - T[done]), rtol=1e-6)
