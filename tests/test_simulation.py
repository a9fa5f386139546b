"""The guarded simulate() helper."""

import numpy as np
import pytest
import control as ct

import iictrl
from iictrl.errors import NonFiniteSignalError, SimulationError


def _integrator():
    return ct.ss([[0.0]], [[1.0]], [[1.0]], [[0.0]], inputs="u",
                 outputs="y", states="x", name="integ")


def test_zero_order_hold_is_exact_for_an_integrator(rng):
    T = np.linspace(0, 1, 101)
    u = rng.normal(size=101)
    resp = iictrl.simulate(_integrator(), T, u, [0.0], hold="zoh")
    expect = np.concatenate([[0], np.cumsum(u[:-1] * np.diff(T))])
    np.testing.assert_allclose(resp.outputs["y"], expect, atol=1e-12)
    assert resp.output_labels == ["y"] and resp.state_labels == ["x"]


def test_linear_hold_matches_input_output_response(rng):
    T = np.linspace(0, 1, 51)
    u = rng.normal(size=51)
    sys = _integrator()
    a = iictrl.simulate(sys, T, u, [0.0], hold="linear")
    b = ct.input_output_response(sys, T, u, [0.0], solve_ivp_kwargs=dict(
        rtol=1e-8, atol=1e-10))
    np.testing.assert_allclose(a.outputs["y"], np.squeeze(b.outputs),
                               atol=1e-12)


@pytest.mark.parametrize("method", ["RK45", "LSODA"])
@pytest.mark.parametrize("hold", ["linear", "zoh"])
def test_blow_up_stops_with_time_and_reason(hold, method):
    """x' = x² from 1: x = 1/(1 − t) escapes at t = 1 s; the run stops
    there, the error naming the time."""
    sys = ct.nlsys(lambda t, x, u, p: x ** 2, None, inputs=0, states="x",
                   outputs="x", name="blowup")
    T = np.linspace(0, 2, 201)
    with np.errstate(over="ignore"), \
            pytest.raises(SimulationError, match=r"at t = 1 s") as info:
        iictrl.simulate(sys, T, 0.0, [1.0], hold=hold, method=method)
    assert info.value.t == pytest.approx(1.0, abs=1e-3)
    assert info.value.response.time[-1] <= info.value.t


def test_nonfinite_state_is_named():
    sys = ct.nlsys(lambda t, x, u, p: np.array([np.inf if t > 0.5 else 0.0]),
                   None, inputs=0, states="q", outputs="q", name="jump")
    with pytest.raises(NonFiniteSignalError, match="'q'"):
        iictrl.simulate(sys, np.linspace(0, 1, 11), 0.0, [0.0], hold="zoh")


def test_bad_arguments():
    sys = _integrator()
    with pytest.raises(ValueError, match="strictly increasing"):
        iictrl.simulate(sys, [0, 1, 1], 0.0, [0.0])
    with pytest.raises(ValueError, match="hold must be"):
        iictrl.simulate(sys, [0, 1], 0.0, [0.0], hold="foh")
    with pytest.raises(ValueError, match="method must be one of"):
        iictrl.simulate(sys, [0, 1], 0.0, [0.0], method="Euler")
    with pytest.raises(ValueError, match="unknown input"):
        iictrl.simulate(sys, [0, 1], {"v": 1.0}, [0.0])
    with pytest.raises(ValueError, match="U must have shape"):
        iictrl.simulate(sys, [0, 1], np.zeros((2, 2)), [0.0])
    with pytest.raises(ValueError, match="X0 must have 1 entries"):
        iictrl.simulate(sys, [0, 1], 0.0, [0.0, 1.0])
    with pytest.raises(NonFiniteSignalError, match="input 'u'"):
        iictrl.simulate(sys, [0, 1], [0.0, np.nan], [0.0])


@pytest.mark.parametrize("hold", ["linear", "zoh"])
@pytest.mark.parametrize("backend", ["interconnect", "numpy", "numba"])
def test_a_guard_keeps_the_run_up_to_the_failure(hold, backend):
    """g_min = 1.8 on ĝ_2 (θ̂(1/m) starts at 2, falls below 1.8 near
    1.5 s): the run stops
    with VanishingEffectivenessError naming time, block and signal, and
    the error carries the trajectory up to the failure, equal to the
    unguarded run's on the shared samples."""
    import dataclasses
    from iictrl.backends.compiled import for_backend
    from iictrl.studies.mds import MDSSettings, mds_closed_loop
    if backend == "numba":
        pytest.importorskip("numba")
    s = MDSSettings()
    T = np.linspace(0, 5, 501)
    guarded = for_backend(mds_closed_loop(
        "sigma", dataclasses.replace(s, g_min=1.8)), backend)
    free = for_backend(mds_closed_loop("sigma", s), backend)
    with pytest.raises(iictrl.VanishingEffectivenessError) as info:
        iictrl.simulate(guarded, T, {"r": 1.0}, hold=hold)
    err = info.value
    assert err.block == "ctrl" and err.signal == "ghat_x2"
    assert 0 < err.t < 5 and abs(err.value) < 1.8 == err.g_min
    part = err.response
    assert part is not None and 1 < len(part.time) <= len(T)
    assert part.time[-1] <= err.t
    assert np.isfinite(part.states).all()
    ref = iictrl.simulate(free, T, {"r": 1.0}, hold=hold)
    n = len(part.time)
    np.testing.assert_array_equal(part.states, ref.states[:, :n])
    assert np.all(np.abs(part.outputs["ghat_x2"]) >= 1.8)


def _guarded_decay(g_min, rate, trips):
    """x' = −rate·x (rate = 0: x' = −1) with a guard that stops when
    x < g_min, the way a controller stops on a vanishing ĝ; every
    evaluation that trips it is counted in `trips`."""
    def update(t, x, u, params):
        if x[0] < g_min:
            trips.append(float(t))
            raise iictrl.VanishingEffectivenessError(
                f"'decay': x = {x[0]:.3g} < {g_min} at t = {t:.6g} s",
                t=float(t), block="decay", signal="x", value=float(x[0]),
                g_min=g_min)
        return -rate * x if rate else -np.ones(1)
    return ct.nlsys(update, None, inputs=0, states="x", outputs="x",
                    name="decay")


@pytest.mark.parametrize("method", ["RK45", "DOP853", "RK23"])
def test_a_guard_tripped_only_inside_trial_steps_does_not_stop_the_run(
        method):
    """x' = −x from 1 never reaches 0, but once x is far below atol the
    explicit methods try stages with x < 0 (the stages of steps their
    error control rejects; 4 to 11 of them over 200 s): the run must go
    on, and
    the solution stays positive and within 1e-7 of e^{−t}. (The implicit
    methods' accepted solutions themselves go below 0 here, at 1e-18; the
    restart path they use is exercised by the test below.)"""
    trips = []
    T = np.linspace(0, 200, 401)
    resp = iictrl.simulate(_guarded_decay(0.0, 1.0, trips), T, None, [1.0],
                           method=method, rtol=1e-8, atol=1e-10)
    x = resp.outputs["x"]
    assert np.all(x > 0) and x[-1] < 1e-80
    np.testing.assert_allclose(x, np.exp(-T), rtol=0, atol=1e-7)
    assert len(trips) >= 1          # the trial path was exercised


@pytest.mark.parametrize("hold", ["linear", "zoh"])
@pytest.mark.parametrize("method", ["RK45", "DOP853", "RK23", "LSODA",
                                    "BDF", "Radau"])
def test_a_guard_the_solution_reaches_stops_at_that_time(hold, method):
    """x' = −1 from 1 reaches the guard x < 0.1 at t = 0.9 s: every method
    stops there with the guard's own error, not a solver failure."""
    trips = []
    with pytest.raises(iictrl.VanishingEffectivenessError,
                       match="'decay'") as info:
        iictrl.simulate(_guarded_decay(0.1, 0.0, trips),
                        np.linspace(0, 2, 21), None, [1.0], hold=hold,
                        method=method)
    assert info.value.t == pytest.approx(0.9, abs=1e-6)
    part = info.value.response
    assert part.time[-1] <= 0.9 and np.all(part.outputs["x"] >= 0.1)


@pytest.mark.parametrize("hold", ["linear", "zoh"])
@pytest.mark.parametrize("method", ["RK45", "DOP853", "RK23", "LSODA",
                                    "BDF", "Radau"])
def test_a_guard_tripped_at_the_start_stops_at_once(hold, method):
    """x(0) = 0.05 is already below the guard 0.1: the run stops at
    t = 0 with the guard's error (a solver given a non-finite first
    derivative would be left without a step size)."""
    with pytest.raises(iictrl.VanishingEffectivenessError) as info:
        iictrl.simulate(_guarded_decay(0.1, 0.0, []), np.linspace(0, 1, 11),
                        None, [0.05], hold=hold, method=method)
    assert info.value.t == 0.0
