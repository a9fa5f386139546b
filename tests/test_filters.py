"""Command filter and prefilter: equivalences, limits, errors."""

import numpy as np
import pytest
import control as ct

import iictrl
from iictrl.errors import NonFiniteSignalError


def _freqresp(sys, w):
    return np.squeeze(sys(1j * w))


def test_filter_dynamics_match_farrell_form_by_hand(rng):
    """q1' = q2, q2' = 2ζω[S_R(ω/(2ζ)(S_M(x_cd) − q1)) − q2] (1e-12)."""
    nch = 4
    wn = rng.uniform(1, 50, nch)
    zeta = rng.uniform(0.3, 2, nch)
    lo = -rng.uniform(0.1, 2, nch)
    hi = rng.uniform(0.1, 2, nch)
    rate = rng.uniform(0.1, 5, nch)
    hi[0], rate[1] = np.inf, np.inf        # one-sided / no rate limit too
    filt = iictrl.command_filter([f"c{j}_cd" for j in range(nch)], wn, zeta,
                                 lo, hi, rate)
    for _ in range(50):
        x = rng.normal(size=2 * nch) * 2
        u = rng.normal(size=nch) * 3
        expect = []
        for j in range(nch):
            q1, q2 = x[2 * j], x[2 * j + 1]
            sm = min(max(u[j], lo[j]), hi[j])
            sr = min(max(wn[j] / (2 * zeta[j]) * (sm - q1), -rate[j]),
                     rate[j])
            expect += [q2, 2 * zeta[j] * wn[j] * (sr - q2)]
        np.testing.assert_allclose(filt.dynamics(0, x, u), expect,
                                   rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(filt.output(0, x, u), x)


def test_filter_linear_region_equals_second_order_tf():
    wn, zeta = 40.0, 0.9
    filt = iictrl.command_filter("x_cd", wn, zeta, lower=-1, upper=1,
                                 rate=100)
    # a point well inside the magnitude limit and the rate limit
    lin = ct.linearize(filt, [0.1, 0.0], [0.1])
    tf = ct.tf([wn ** 2], [1, 2 * zeta * wn, wn ** 2])
    w = np.logspace(-1, 3, 60)
    # x_c output only; the filter is linear here, so finite differencing
    # is exact up to rounding (tolerance 1e-7 relative)
    got = _freqresp(lin[0, 0], w)
    np.testing.assert_allclose(got, _freqresp(tf, w), rtol=1e-7)
    # and x_c_dot = s * x_c
    np.testing.assert_allclose(_freqresp(lin[1, 0], w),
                               1j * w * _freqresp(tf, w), rtol=1e-7)


def test_prefilter_is_second_order_tf():
    pre = iictrl.reference_prefilter(2.0, 0.7, acceleration=True)
    tf = ct.tf([4.0], [1, 2 * 0.7 * 2.0, 4.0])
    w = np.logspace(-2, 2, 40)
    s = 1j * w
    np.testing.assert_allclose(_freqresp(pre[0, 0], w), _freqresp(tf, w),
                               rtol=1e-12)
    np.testing.assert_allclose(_freqresp(pre[1, 0], w),
                               s * _freqresp(tf, w), rtol=1e-12)
    np.testing.assert_allclose(_freqresp(pre[2, 0], w),
                               s ** 2 * _freqresp(tf, w), rtol=1e-10)


def test_limits_hold_for_random_input_sequences(rng):
    nch = 3
    lower = -rng.uniform(0.2, 2.0, nch)
    upper = rng.uniform(0.2, 2.0, nch)
    rate = rng.uniform(0.5, 5.0, nch)
    wn = rng.uniform(5.0, 50.0, nch)
    zeta = rng.uniform(1.0, 2.0, nch)      # magnitude holds for ζ >= 1
    names = [f"c{j}_cd" for j in range(nch)]
    filt = iictrl.command_filter(names, wn, zeta, lower, upper, rate)
    dt = 0.05
    T = np.arange(0, 20 + dt / 2, dt)
    # piecewise-constant commands well past the limits: 1 s dwells (limits
    # reached) followed by fast switching (rate limit active)
    slow = np.repeat(rng.uniform(-4, 4, (nch, 11)), 20, axis=1)
    fast = rng.uniform(-4, 4, (nch, len(T) - slow.shape[1]))
    U = np.hstack([slow, fast])
    resp = iictrl.simulate(filt, T, U, np.zeros(2 * nch), hold="zoh",
                           rtol=1e-10, atol=1e-12)
    # tolerance: 100x the absolute solver tolerance
    tol = 1e-10
    for j in range(nch):
        xc = resp.outputs[f"c{j}_c"]
        xcd = resp.outputs[f"c{j}_c_dot"]
        assert xc.max() <= upper[j] + tol
        assert xc.min() >= lower[j] - tol
        assert np.abs(xcd).max() <= rate[j] + tol
        # the limits are actually reached, so the test can fail
        assert xc.max() > upper[j] - 0.05 or xc.min() < lower[j] + 0.05
        assert np.abs(xcd).max() > 0.9 * rate[j]


def test_rate_limited_ramp_matches_analytic_slope():
    wn, zeta, R = 20.0, 1.0, 2.0
    filt = iictrl.command_filter("x_cd", wn, zeta, rate=R)
    T = np.linspace(0, 1.0, 1001)
    resp = iictrl.simulate(filt, T, 10.0, [0.0, 0.0], rtol=1e-11,
                           atol=1e-13)
    a = 2 * zeta * wn
    q2 = R * (1 - np.exp(-a * T))
    q1 = R * (T - (1 - np.exp(-a * T)) / a)
    # the rate command stays saturated while wn/(2ζ)(10 − q1) >= R
    sat = wn / (2 * zeta) * (10.0 - q1) >= R
    assert sat.all()
    np.testing.assert_allclose(resp.outputs["x_c"], q1, atol=1e-9)
    np.testing.assert_allclose(resp.outputs["x_c_dot"], q2, atol=1e-9)
    assert resp.outputs["x_c_dot"][-1] == pytest.approx(R, abs=1e-9)


@pytest.mark.parametrize("kwargs, match", [
    (dict(omega_n=0.0), "omega_n"),
    (dict(omega_n=-3.0), "omega_n"),
    (dict(omega_n=np.nan), "omega_n"),
    (dict(omega_n=np.inf), "omega_n"),
    (dict(omega_n=10, zeta=0.0), "zeta"),
    (dict(omega_n=10, lower=1.0, upper=1.0), "lower must be < upper"),
    (dict(omega_n=10, lower=2.0, upper=1.0), "lower must be < upper"),
    (dict(omega_n=10, lower=np.nan), "lower"),
    (dict(omega_n=10, rate=0.0), "rate"),
    (dict(omega_n=10, rate=np.nan), "rate"),
    (dict(omega_n=[10, 20]), "omega_n must have shape"),
])
def test_filter_rejects_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        iictrl.command_filter("x_cd", **kwargs)


def test_filter_rejects_bad_names():
    with pytest.raises(TypeError, match="inputs"):
        iictrl.command_filter([1], 10)
    with pytest.raises(ValueError, match="outputs must have 2 entries"):
        iictrl.command_filter("x_cd", 10, outputs=["a"])


def test_filter_nonfinite_input_stops_with_name():
    filt = iictrl.command_filter("x2_cd", 10)
    with pytest.raises(NonFiniteSignalError, match="x2_cd.*t = 0.5"):
        filt.dynamics(0.5, [0.0, 0.0], [np.nan])


def test_prefilter_rejects_bad_arguments():
    with pytest.raises(ValueError, match="omega_n"):
        iictrl.reference_prefilter(0.0)
    with pytest.raises(ValueError, match="zeta"):
        iictrl.reference_prefilter(1.0, zeta=-1)
