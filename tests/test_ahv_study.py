"""The AHV flight-control study: error dynamics, a shortened Fig. 5, CLI."""

import dataclasses
import json

import numpy as np
import pytest

import iictrl
from iictrl.plants import ahv_regressors as R
from iictrl.studies import ahv as study

pytestmark = pytest.mark.filterwarnings(
    "ignore::iictrl.adaptive.TheoremAssumptionWarning")


@pytest.mark.parametrize("design", ["default", "previous"])
def test_compensated_errors_satisfy_43_51_56_62_along_trajectory(design):
    """Rigid design loop, exact parameters: the x̄ lines hold exactly.

    With actuators between the filtered commands and the plant the last
    step of each loop has the extra term ĝ(u − u_c) (the paper assumes
    u = u_c), and the flight-path step the non-parametric
    Δ_γ = C_L^δe q̄S/(mV)(δe − δe_ref) from the elevator-lift entry taken
    at δe_ref: the low-passed deflection δe_lp (default design) or the
    nominal trim deflection (previous design); both are written out here,
    and so is the speed step's Δ_V = (q̄S/m)(θ_CD_de2 (δe_lp² − δe²)
    + θ_CD_de (δe_lp − δe)) from its elevator-drag entries taken at
    δe_lp (the default's ``drag_reads``). The α protection of the default
    design sits before the α filter, so its limit enters like a filter
    error (through ξ_γ) and leaves the lines unchanged. The default's
    speed integral shifts the reference the speed step tracks (V_ref,i,
    with derivative V̇_ref passed): (43) holds for x̄_V = V − V_ref,i − ξ_V
    with V̇_ref, and V̇_ref,i is checked against its own equation.
    Derivatives come from the closed loop's own right-hand side;
    tolerance: rounding.
    """
    base = study.AHVSettings() if design == "default" else \
        study.AHVSettings.previous()
    s = dataclasses.replace(base, uncertainty={})
    sys = study.ahv_closed_loop("sigma", s, plant="rigid")
    x0, trim_res = study.ahv_initial_state(sys, s)
    T = np.linspace(0, 8, 161)
    resp = iictrl.simulate(sys, T, {"V_r": s.V0 + 100, "h_r": s.h0 + 1000},
                           x0, rtol=1e-8, atol=1e-10)
    truth = R.true_theta(sys.syslist[-1].params["ahv"])
    truth["a_g"] = 1.0
    p = sys.syslist[-1].params["ahv"]
    blocks = {b.name: b for b in sys.syslist}
    lab = sys.state_labels
    de_ref = iictrl.trim(iictrl.ahv_rigid(p), s.V0, s.h0).inputs["delta_e"]
    worst = {}
    for j in range(0, len(T), 8):
        t, x, u = T[j], resp.states[:, j], resp.inputs[:, j]
        y = dict(zip(sys.output_labels, resp.outputs[:, j]))
        d = dict(zip(lab, sys.dynamics(t, x, u)))
        steps = {}
        for name in ("vctrl", "hctrl"):
            blk = blocks[name]
            law = iictrl.controller_law(blk)
            xs = np.array([x[lab.index(f"{name}_{st}")]
                           for st in blk.state_labels])
            us = np.array([y[n] for n in blk.input_labels])
            for st, q in zip(law.steps, law.evaluate(t, xs, us)):
                theta_true = np.array([truth[n] for n in st.spec.parameters])
                q["ttPhi"] = (q["theta"] - theta_true) @ q["Phi"]
                q["k"] = st.k
                steps[st.spec.state] = q
        V, g, a, Q = (steps[n] for n in ("V", "gamma", "alpha", "Q"))
        ref = y["delta_e_lp"] if s.delta_e_lowpass is not None else de_ref
        dgamma_lift = truth["g_CL_de"] * y["qbar"] * p.S / (p.m * y["V"]) \
            * (y["delta_e"] - ref)
        # the speed step's elevator drag at δe_lp (drag_reads): the
        # remainder of (37)'s −θ_CD_de2 δe² − θ_CD_de δe, by hand
        de_v = y["delta_e_lp"] if s.drag_reads == "delta_e_lp" \
            else y["delta_e"]
        dV_drag = y["qbar"] * p.S / p.m * (
            truth["v_CD_de2"] * (de_v ** 2 - y["delta_e"] ** 2)
            + truth["v_CD_de"] * (de_v - y["delta_e"]))
        cases = {
            "(43) V": (d["ahv_V"] - d["V_pre_V_ref"] - d["vctrl_xi_V"],
                       -V["k"] * V["xbar"] - V["ttPhi"]
                       + V["ghat"] * (y["phi"] - y["phi_c"]) + dV_drag,
                       abs(d["ahv_V"]) + abs(d["V_pre_V_ref"]) + 1e-3),
            "(51) gamma": (d["ahv_gamma"] - d["gamma_filter_gamma_c"]
                           - d["hctrl_xi_gamma"],
                           -g["k"] * g["xbar"] - g["ttPhi"]
                           + g["ghat"] * a["xbar"] + dgamma_lift,
                           abs(d["ahv_gamma"]) + 1e-3),
            "(56) alpha": (d["ahv_alpha"] - d["alpha_filter_alpha_c"]
                           - d["hctrl_xi_alpha"],
                           -a["k"] * a["xbar"] + Q["xbar"]
                           - g["ghat"] * g["xbar"],
                           abs(d["ahv_alpha"]) + 1e-3),
            "(62) Q": (d["ahv_Q"] - d["Q_filter_Q_c"] - d["hctrl_xi_Q"],
                       -Q["k"] * Q["xbar"] - Q["ttPhi"] - a["xbar"]
                       + Q["ghat"] * (y["delta_e"] - y["delta_e_c"]),
                       abs(d["ahv_Q"]) + 1e-3),
        }
        if s.k_Vi:
            # the speed step tracks V_ref,i (the speed integral) with the
            # reference derivative V̇_ref: x̄_V = V − V_ref,i − ξ_V, and
            # V̇_ref,i − V̇_ref = −(k_Vi/k_V)(V − V_ref) unless held at a
            # throttle limit, so dx̄_V/dt is (43) plus (k_Vi/k_V) ż_V
            ref_i = x[lab.index("speed_integral_V_refi")]
            e = y["V"] - y["V_ref"]
            _, phi_lo, phi_hi, *_ = s.filters["phi"]
            passed = min(max(y["phi_cdp"], phi_lo), phi_hi)
            held = (passed < y["phi_cd"] and e < 0) or \
                (passed > y["phi_cd"] and e > 0)
            cases["V_ref,i"] = (
                d["speed_integral_V_refi"] - d["V_pre_V_ref"],
                0.0 if held else -(s.k_Vi / s.k_V) * e,
                abs(d["V_pre_V_ref"]) + 1e-3)
            cases["xbar_V"] = (V["xbar"], y["V"] - ref_i
                               - x[lab.index("vctrl_xi_V")], 1.0)
        for key, (lhs, rhs, scale) in cases.items():
            worst[key] = max(worst.get(key, 0.0), abs(lhs - rhs) / scale)
    for key, err in worst.items():
        assert err < 1e-9, (key, err)
    # the run exercised the loops (and, in the default, the integral)
    assert np.abs(resp.outputs["xbar_Q"]).max() > 1e-4
    if s.k_Vi:
        assert "V_ref,i" in worst
        assert np.abs(resp.states[lab.index("speed_integral_V_refi")]
                      - resp.states[lab.index("V_pre_V_ref")]).max() > 1e-3
    assert np.abs(resp.outputs["delta_e"] - de_ref).max() > 1e-3


@pytest.fixture(scope="module")
def short_fig5():
    """A shortened but honest Fig. 5: a smaller, faster manoeuvre.

    Hard-case ΔC, flexible truth model, σ-modification; +30 ft/s and
    +300 ft through prefilters of 0.2 rad/s (the study: +100 ft/s,
    +1000 ft, 0.1 rad/s, 150 s); the manoeuvre is over by 80 s, the run
    goes on holding the references to 400 s (the study's hold: 600 s).
    Run on the numba backend when installed (tested equal to the
    interconnection in test_compiled/test_fused).
    """
    s = dataclasses.replace(study.AHVSettings(), dV=30.0, dh=300.0,
                            V_omega=0.2, h_omega=0.2)
    resp = study.run_ahv("fig5", "sigma", settings=s, horizon=400.0, dt=0.5,
                         backend="auto")
    return s, resp


def test_short_fig5_tracks_and_respects_limits(short_fig5):
    s, resp = short_fig5
    m = study.ahv_metrics(resp, s)
    assert m["V_error"]["max_last"] < 1.0
    assert m["h_error"]["max_last"] < 10.0
    # and already within 30 s from 55 s: |h - h_ref| falls below 10 ft for
    # good at 50.5 s (the earlier default, coupled_throttle(), at 44 s:
    # the slower altitude loop is the adverse-vertex redesign's price,
    # docs/ahv-study.md)
    t = resp.time
    w = (t >= 55) & (t <= 85)
    assert np.abs(resp.outputs["V"] - resp.outputs["V_ref"])[w].max() < 1.0
    assert np.abs(resp.outputs["h"] - resp.outputs["h_ref"])[w].max() < 10.
    lo, hi = m["alpha_peak"]["command_limits"]
    assert lo - 1e-3 <= m["alpha_peak"]["min"] <= m["alpha_peak"]["max"] \
        <= hi + 1e-3
    for name, act in m["actuators"].items():
        assert act["within_limits"], name
    for k, val in m["eta_peak"].items():
        assert np.isfinite(val) and val < 5.0, k
    # no sustained oscillation at the end (the pure law of the full Fig. 5
    # swings φ over 0.53 there)
    assert m["late_peak_to_peak"]["phi"] < 0.01
    assert m["late_peak_to_peak"]["delta_e"] < np.deg2rad(0.1)


def test_short_fig5_estimates_settle(short_fig5):
    """σ-modification: no estimate moves in the last 100 s by more than
    1 % of its range over the run (leakage time constant τ = 50 s)."""
    s, resp = short_fig5
    t = resp.time
    tail = t >= t[-1] - 100
    for n in resp.output_labels:
        if n.startswith("est_"):
            y = resp.outputs[n]
            rng = y.max() - y.min()
            assert y[tail].max() - y[tail].min() <= 0.01 * rng + 1e-12, n


def test_reproduce_fig5_and_fig6_files(tmp_path):
    from iictrl.cli import main
    out = tmp_path / "r"
    assert main(["reproduce", "fig5", "--out", str(out), "--horizon",
                 "4"]) == 0
    assert main(["reproduce", "fig6", "--out", str(out), "--horizon", "2",
                 "--seed", "3"]) == 0
    for fig in ("fig5", "fig6"):
        assert (out / f"{fig}.png").stat().st_size > 10_000
        header = (out / f"{fig}_sigma.csv").read_text().splitlines()[0]
        cols = header.split(",")
        for c in ("time", "V", "h", "V_ref", "h_ref", "gamma", "alpha", "Q",
                  "phi", "delta_e", "eta1", "eta2_dot", "est_v_CT_phi",
                  "est_q_CM_de"):
            assert c in cols, (fig, c)
        rep = json.loads((out / f"{fig}_metrics.json").read_text())
        for law in ("sigma", "pure"):
            m = rep["laws"][law]
            assert set(m) >= {"V_error", "h_error", "alpha_peak",
                              "actuators", "tv", "eta_peak"}
            assert m["actuators"]["delta_e"]["time_saturated"] >= 0
    rep6 = json.loads((out / "fig6_metrics.json").read_text())
    assert rep6["seed"] == 3


def test_fig6_noise_is_reproducible_by_seed():
    a = study.run_ahv("fig6", "sigma", seed=5, horizon=0.3)
    b = study.run_ahv("fig6", "sigma", seed=5, horizon=0.3)
    c = study.run_ahv("fig6", "sigma", seed=6, horizon=0.3)
    np.testing.assert_array_equal(a.inputs, b.inputs)
    assert not np.array_equal(a.inputs, c.inputs)
    w = a.inputs[a.input_labels.index("w_V")]
    assert 3 < np.std(w) < 20          # variance 100


def test_bad_study_arguments():
    with pytest.raises(ValueError, match="law must be one of"):
        study.ahv_closed_loop("mrac")
    with pytest.raises(ValueError, match="plant must be"):
        study.ahv_closed_loop("sigma", plant="elastic")
    with pytest.raises(ValueError, match="case must be one of"):
        study.run_ahv("fig7")


def test_delayed_loop_starts_at_rest_and_rejects_bad_tau():
    s = study.AHVSettings()
    sys, x0 = study.ahv_delayed_loop(0.02, "sigma", s)
    base = study.ahv_closed_loop("sigma", s)
    xb, _ = study.ahv_initial_state(base, s)
    u = np.array([s.V0, s.h0, 0.0, 0.0])
    d = dict(zip(sys.state_labels, sys.dynamics(0.0, x0, u)))
    d0 = dict(zip(base.state_labels, base.dynamics(0.0, xb, u)))
    # the delay block at rest on δe_c(0) changes nothing at t = 0
    assert max(abs(d[k] - d0[k]) for k in d0) < 1e-12
    assert max(abs(d[k]) for k in d if k.startswith("delay_")) < 1e-12
    assert len([k for k in d if k.startswith("delay_")]) == 3
    with pytest.raises(ValueError, match="tau must be > 0"):
        study.ahv_delayed_loop(0.0)
