"""The MDS study: error dynamics (35) along trajectories, the Fig. 2 case."""

import numpy as np
import pytest

from iictrl.studies.mds import (ESTIMATES, MDSSettings, mds_closed_loop,
                                mds_metrics, mds_noise, run_mds)


def _closed_loop_derivatives(sys, resp):
    """ẋ of the closed loop at every sample, from the model itself."""
    return np.column_stack([
        sys.dynamics(t, resp.states[:, k], resp.inputs[:, k])
        for k, t in enumerate(resp.time)])


@pytest.mark.parametrize("case", ["fig2", "fig3"])
def test_compensated_errors_satisfy_eq35_along_trajectory(case):
    """First two lines of eq. (35), with derivatives from the model.

    dx̄1/dt = −k1 x̄1 + x̄2 and dx̄2/dt = −k2 x̄2 − θ̃ᵀΦ − x̄1 + Δ/m, where
    x̄1 = x1 − x_d − ξ1, x̄2 = x2 − x2_c − ξ2 and the derivatives of x1, x2,
    x_d, x2_c, ξ1, ξ2 are the closed loop's own right-hand side at points
    of a simulated trajectory. The identity is exact (docs/method.md), so the
    tolerance is rounding: 1e-10 relative to the size of the terms.
    """
    s = MDSSettings()
    sys = mds_closed_loop("sigma", s)
    horizon = 3.0
    resp = run_mds(case, "sigma", seed=3, settings=s, horizon=horizon)
    keep = slice(None, None, 25)
    t = resp.time[keep]
    X = resp.states[:, keep]
    U = resp.inputs[:, keep]
    Y = {n: resp.outputs[n][keep] for n in resp.output_labels}
    dX = np.column_stack([sys.dynamics(tk, X[:, k], U[:, k])
                          for k, tk in enumerate(t)])
    d = {lab: dX[j] for j, lab in enumerate(sys.state_labels)}
    Delta = U[sys.input_labels.index("Delta")]
    if case == "fig3":
        assert np.abs(Delta).max() > 30        # noise really is on

    xbar1_dot = d["mds_x1"] - d["prefilter_x_d"] - d["ctrl_xi_x1"]
    xbar2_dot = d["mds_x2"] - d["x2_filter_x2_c"] - d["ctrl_xi_x2"]
    xb1, xb2 = Y["xbar_x1"], Y["xbar_x2"]
    np.testing.assert_allclose(
        xb1, Y["x1"] - Y["x_d"] - X[sys.state_labels.index("ctrl_xi_x1")],
        atol=1e-14)
    rhs1 = -s.k1 * xb1 + xb2
    truth = s.true_parameters()
    theta_tilde = np.array([Y[p] - truth[p] for p in ESTIMATES])
    Phi = np.array([-Y["x1"], -Y["x2"], np.ones_like(t), Y["u_c"]])
    rhs2 = -s.k2 * xb2 - np.sum(theta_tilde * Phi, axis=0) - xb1 + Delta / s.m
    scale1 = np.abs(d["mds_x1"]).max() + np.abs(d["prefilter_x_d"]).max()
    scale2 = np.abs(d["mds_x2"]).max() + np.abs(d["x2_filter_x2_c"]).max()
    np.testing.assert_allclose(xbar1_dot, rhs1, atol=1e-10 * scale1)
    np.testing.assert_allclose(xbar2_dot, rhs2, atol=1e-10 * scale2)
    # the errors are not trivially zero on this trajectory
    assert np.abs(xb1).max() > 1e-3 and np.abs(rhs2).max() > 1e-2


def test_compensated_error_integrates_consistently():
    """x̄1(t) − x̄1(0) equals ∫(−k1 x̄1 + x̄2)dt along the Fig. 2 run.

    Trapezoid rule on the 1 ms grid: error ~ T·dt²·max|x̄1'''|/12, well
    below the 1e-6 used here for this smooth case.
    """
    s = MDSSettings()
    resp = run_mds("fig2", "sigma", settings=s, horizon=5.0)
    t = resp.time
    xb1, xb2 = resp.outputs["xbar_x1"], resp.outputs["xbar_x2"]
    f = -s.k1 * xb1 + xb2
    integral = np.concatenate([[0], np.cumsum(np.diff(t) * (f[1:] + f[:-1])
                                              / 2)])
    np.testing.assert_allclose(xb1 - xb1[0], integral, atol=1e-6)
    assert np.abs(xb1).max() > 1e-3


@pytest.mark.slow
def test_fig2_case_tracks_and_respects_limits():
    s = MDSSettings()
    for law in ("sigma", "pure"):
        resp = run_mds("fig2", law, settings=s)
        assert resp.time[-1] == pytest.approx(30.0)
        assert abs(resp.outputs["x1"][-1] - 1.0) < 1e-3
        m = mds_metrics(resp, s)
        for sig, entry in m["limits"].items():
            # the filters hold every limit: exactly for the magnitudes, and
            # for the rates up to the solver's error (a rate state tends
            # to its limit from below, ẋ = 2ζω(limit − x), and the dense
            # output of an RK45 step across the corner where the rate
            # leaves its limit may overshoot). Measured on the first 6 s,
            # rtol 0.9e-8 to 1.2e-8, scipy's RK45 and the compiled one
            # (12 runs): up to 1.29e-6 relative, 2.4e-8 for scipy at
            # exactly 1e-8; the bound is 300·rtol = 3e-6
            tol = 300 * s.rtol if sig.endswith("_dot") else 1e-9
            assert entry["max_abs"] <= entry["limit"] * (1 + tol), sig
        # docs/method.md: x_2c magnitude, its rate and u_c magnitude are
        # reached during the transient
        for sig in ("x2_c", "x2_c_dot", "u_c"):
            assert m["limits"][sig]["max_abs"] > 0.99 * m["limits"][sig][
                "limit"], sig


def test_noise_is_reproducible_and_has_the_stated_statistics():
    s = MDSSettings()
    T, a = mds_noise(7, s)
    _, b = mds_noise(7, s)
    _, c = mds_noise(8, s)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert T[1] - T[0] == pytest.approx(1e-3) and T[-1] == pytest.approx(30)
    # 30,001 samples: the sample variance is within 5 % of 500 (its
    # standard error is 500·sqrt(2/N) = 0.8 %)
    assert np.var(a) == pytest.approx(500, rel=0.05)
    assert abs(np.mean(a)) < 4 * np.sqrt(500 / len(a))


def test_zoh_noise_run_is_converged_in_solver_tolerance():
    """Tightening rtol/atol 100x changes x1 by far less than 1e-5."""
    import dataclasses
    s = MDSSettings()
    tight = dataclasses.replace(s, rtol=1e-10, atol=1e-12)
    a = run_mds("fig3", "pure", seed=1, settings=s, horizon=1.0)
    b = run_mds("fig3", "pure", seed=1, settings=tight, horizon=1.0)
    assert np.abs(a.outputs["x1"] - b.outputs["x1"]).max() < 1e-7


def test_unknown_law_and_case_are_rejected():
    with pytest.raises(ValueError, match="law must be one of"):
        mds_closed_loop("lyapunov")
    with pytest.raises(ValueError, match="case must be one of"):
        run_mds("fig4")


def test_transient_metrics_of_a_second_order_step():
    """Overshoot 100 exp(−ζπ/√(1−ζ²)) % at t_p = π/ω_d, from a step that
    starts at 3 and goes to 5 (the start is taken off, as for the AHV's
    V and h), and the largest tracking error where it is."""
    from iictrl import transient_metrics
    from iictrl.studies import mds
    assert mds.transient_metrics is transient_metrics   # the 0.2 name
    zeta, wn = 0.3, 2.0
    wd = wn * np.sqrt(1 - zeta ** 2)
    t = np.linspace(0, 20, 200001)
    unit = 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / np.sqrt(
        1 - zeta ** 2) * np.sin(wd * t))
    y = 3 + 2 * unit
    ref = np.where(t < 4, y, 5.0)          # the error peaks after t = 4 s
    m = transient_metrics(t, y, ref, final=5.0, start=3.0)
    expected = 100 * np.exp(-zeta * np.pi / np.sqrt(1 - zeta ** 2))
    assert m["overshoot_percent"] == pytest.approx(expected, rel=1e-6)
    assert m["peak_time"] == pytest.approx(np.pi / wd, abs=1e-4)
    assert m["peak"] == pytest.approx(3 + 2 * (1 + expected / 100),
                                      rel=1e-9)
    late = t >= 4
    k = np.argmax(np.abs(y - 5.0) * late)
    assert m["peak_error"] == pytest.approx(abs(y[k] - 5.0))
    assert m["peak_error_time"] == pytest.approx(t[k])
    # 2 % settling: the last time the response is outside the band
    outside = np.flatnonzero(np.abs(unit - 1) >= 0.02)
    assert m["settling_time"] == pytest.approx(t[outside[-1] + 1], abs=1e-3)
    # the definitions are python-control's
    import control as ct
    info = ct.step_info(unit, t, yfinal=1.0)
    for ours, theirs in (("overshoot_percent", "Overshoot"),
                         ("rise_time", "RiseTime"),
                         ("settling_time", "SettlingTime"),
                         ("peak_time", "PeakTime")):
        assert m[ours] == pytest.approx(info[theirs], rel=1e-12)


def test_the_figure_helpers_draw_into_a_given_figure_and_keep_the_backend():
    import matplotlib
    import matplotlib.pyplot as plt
    from iictrl.plotting import plot_mds_figure
    from iictrl.studies.mds import run_mds
    backend = matplotlib.get_backend()
    s = MDSSettings()
    resp = {"sigma": run_mds("fig2", "sigma", settings=s, horizon=2.0)}
    mine = plt.figure()
    try:
        fig = plot_mds_figure(resp, s, title="t", fig=mine)
        assert fig is mine and len(fig.axes) == 4
        assert {a.get_title()[:3] for a in fig.axes} == {
            "(a)", "(b)", "(c)", "(d)"}
        assert matplotlib.get_backend() == backend
    finally:
        plt.close(mine)


def test_transient_metrics_of_a_run_too_short_to_settle_are_nan():
    from iictrl import transient_metrics
    from iictrl.studies import mds
    assert mds.transient_metrics is transient_metrics   # the 0.2 name
    t = np.linspace(0, 1, 11)
    m = transient_metrics(t, 0.5 * t, t, final=1.0)
    assert np.isnan(m["settling_time"]) and np.isnan(m["rise_time"])
    assert m["overshoot_percent"] == 0.0 and m["peak"] == 0.5
    with pytest.raises(ValueError, match="final must differ"):
        transient_metrics(t, t, t, final=0.0)


def test_the_seed_study_on_the_numba_backend_gives_the_same_metrics():
    """mds_seed_study(backend='numba'): the compiled RK45 with held noise
    takes scipy's steps, so each seed's metrics match the default path's
    to far below their spread over seeds (1e-6 relative)."""
    pytest.importorskip("numba")
    from iictrl.studies.mds import mds_seed_study
    kw = dict(seeds=[0, 1], laws=("sigma",), horizon=0.5, workers=1)
    a = mds_seed_study(**kw)["sigma"]
    b = mds_seed_study(**kw, backend="numba")["sigma"]
    for ma, mb in zip(a, b):
        assert ma["seed"] == mb["seed"]
        for key in ("rms_error", "max_error", "tv_u_c"):
            assert mb[key] == pytest.approx(ma[key], rel=1e-6)
    assert a[0]["rms_error"] != pytest.approx(a[1]["rms_error"], rel=1e-3)


@pytest.mark.parametrize("bad, match", [
    (dict(t=[0.0, 0.0, 1.0]), "t must be a 1-D array of at least 2 strictly"),
    (dict(y=[0.0, 1.0]), r"y must have the shape of t \(3,\)"),
    (dict(y_ref=np.zeros((3, 1))), r"y_ref must have the shape of t"),
    (dict(final=0.0), "final must differ from start"),
    (dict(final=np.nan), "final and start must be finite"),
    (dict(threshold=0.0), r"threshold must be in \(0, 1\)"),
    (dict(threshold=1.5), r"threshold must be in \(0, 1\)"),
])
def test_transient_metrics_names_a_bad_argument(bad, match):
    from iictrl import transient_metrics
    args = dict(t=[0.0, 1.0, 2.0], y=[0.0, 1.1, 1.0], y_ref=[1.0] * 3,
                final=1.0)
    args.update(bad)
    with pytest.raises(ValueError, match=match):
        transient_metrics(**args)
