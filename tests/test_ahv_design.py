"""The blocks of the AHV redesign against their equations written out by
hand: the elevator low-pass, the α and throttle protections, φ_γ1 at a
named deflection signal; the settings of the new and the previous design;
and short runs of hard cases through the campaign code."""

import dataclasses

import numpy as np
import pytest

import iictrl
from iictrl.studies.ahv_control import (alpha_protection, elevator_lowpass,
                                 throttle_protection)
from iictrl.studies.campaign import corner_draws, run_chunk
from iictrl.plants import ahv_regressors as R
from iictrl.studies import ahv as study

P = iictrl.AHVParameters()


def test_elevator_lowpass_is_first_order_at_omega():
    w = 0.5
    lp = elevator_lowpass(w)
    # δe_lp' = ω (δe − δe_lp), y = δe_lp
    np.testing.assert_array_equal(lp.A, [[-w]])
    np.testing.assert_array_equal(lp.B, [[w]])
    np.testing.assert_array_equal(lp.C, [[1.0]])
    np.testing.assert_array_equal(lp.D, [[0.0]])
    assert lp.input_labels == ["delta_e"]
    assert lp.output_labels == ["delta_e_lp"]
    for bad in (0.0, -1.0, np.nan):
        with pytest.raises(ValueError, match="omega"):
            elevator_lowpass(bad)


def _protected(cmd, x, de, s, hi, lo):
    # cmd_p = min(max(cmd, x − (δe − δe_lower)/s), x + (δe_upper − δe)/s)
    upper = x + (hi - de) / s
    lower = x - (de - lo) / s
    return min(max(cmd, lower), upper)


# (builder, signal, slope [rad per unit of the signal], command range,
#  signal range): the α protection and the throttle protection
PROTECTIONS = [
    (alpha_protection, "alpha", 4.0, (-0.2, 0.3), (-0.05, 0.1)),
    (throttle_protection, "phi", 0.13, (0.0, 1.3), (0.05, 1.2)),
]


@pytest.mark.parametrize("build, sig, s, cmd_range, x_range", PROTECTIONS,
                         ids=["alpha", "throttle"])
def test_protection_is_the_authority_limit(rng, build, sig, s, cmd_range,
                                           x_range):
    hi, lo = np.deg2rad(24.0), np.deg2rad(-25.0)
    blk = build(s, hi, lo)
    assert blk.input_labels == [f"{sig}_cd", sig, "delta_e"]
    assert blk.output_labels == [f"{sig}_cdp"]
    hits = {"upper": 0, "lower": 0, "free": 0}
    for _ in range(300):
        cmd, x = rng.uniform(*cmd_range), rng.uniform(*x_range)
        de = rng.uniform(-0.55, 0.55)
        want = _protected(cmd, x, de, s, hi, lo)
        got = blk.output(0.0, [], [cmd, x, de])[0]
        assert got == pytest.approx(want, rel=1e-14, abs=1e-16)
        key = "free" if want == cmd else ("upper" if want < cmd else "lower")
        hits[key] += 1
    # every branch of the limit was exercised
    assert min(hits.values()) > 10


@pytest.mark.parametrize("build, sig, s, cmd_range, x_range", PROTECTIONS,
                         ids=["alpha", "throttle"])
def test_protection_batch_and_kernel_equal_the_block(rng, build, sig, s,
                                                     cmd_range, x_range):
    pytest.importorskip("numba")
    from iictrl.studies.ahv_control import authority_limit_output
    from iictrl.backends.fused import _jitted
    hi, lo = 0.4, -0.4
    blk = build(s, hi, lo)
    U = np.vstack([rng.uniform(*cmd_range, 50), rng.uniform(*x_range, 50),
                   rng.uniform(-0.5, 0.5, 50)])
    batch = blk.outfcn(0.0, np.zeros((0, 50)), U, {})[0]
    p = blk.outfcn.record.value
    for k in range(50):
        one = blk.output(0.0, [], U[:, k])[0]
        assert batch[k] == one
        assert _jitted(authority_limit_output)(0.0, np.zeros(0), U[:, k],
                                               p)[0] == one


@pytest.mark.parametrize("build", [alpha_protection, throttle_protection])
def test_protection_rejects_bad_limits(build):
    with pytest.raises(ValueError, match="slope"):
        build(0.0, 0.4, -0.4)
    with pytest.raises(ValueError, match="slope"):
        build(-0.1, 0.4, -0.4)
    with pytest.raises(ValueError, match="delta_e_lower"):
        build(4.0, 0.1, 0.2)


def test_trim_elevator_slope_in_throttle_is_the_thrust_moment():
    """∂δe_trim/∂φ at fixed α = z_T C_Tφ(α)/(c̄ |C_M^δe|): the pitching
    moment of iictrl.plants.ahv.ahv_forces set to zero for two throttles
    (the slope the throttle protection's s stands for)."""
    from scipy.optimize import brentq
    from iictrl.plants.ahv import ahv_forces
    p = iictrl.AHVParameters()
    c = p.coefficients()
    V, h, a = 7846.4, 85000.0, 0.0265

    def trim_de(phi):
        return brentq(lambda de: ahv_forces(V, h, a, phi, de, p)[4],
                      -1.0, 1.0, xtol=1e-14)

    slope = (trim_de(0.8) - trim_de(0.3)) / 0.5
    ct_phi = (c["CT_phi_a3"] * a ** 3 + c["CT_phi_a2"] * a ** 2
              + c["CT_phi_a1"] * a + c["CT_phi"])
    want = p.zT * ct_phi / (p.cbar * abs(c["CM_de"] + p.k_ec * c["CM_dc"]))
    assert slope > 0                # more throttle needs more nose-down δe
    assert slope == pytest.approx(want, rel=1e-9)


def test_flight_path_regressor_at_a_named_deflection_signal(rng):
    reg = R.FlightPathRegressors(P, "delta_e_lp")
    assert reg.delta_e_signal == "delta_e_lp"
    for _ in range(20):
        sig = dict(V=rng.uniform(7000, 9000), alpha=rng.uniform(0, 0.08),
                   phi=rng.uniform(0.1, 1.0), qbar=rng.uniform(1500, 2500),
                   delta_e=rng.uniform(-0.3, 0.3),
                   delta_e_lp=rng.uniform(-0.3, 0.3))
        a, phi = sig["alpha"], sig["phi"]
        k = sig["qbar"] * P.S / (P.m * sig["V"])
        sa = np.sin(a)
        want = k * np.array([sig["delta_e_lp"], 1.0, a ** 3 * phi * sa,
                             a ** 2 * phi * sa, a * phi * sa, phi * sa,
                             a ** 3 * sa, a ** 2 * sa, a * sa, sa])
        np.testing.assert_allclose(reg.phi1(sig), want, rtol=1e-14)
    # the measured δe is not read: the regressor follows δe_lp alone
    sig["delta_e"] = 123.0
    np.testing.assert_allclose(reg.phi1(sig), want, rtol=1e-14)
    kern = reg._iictrl_kernel("phi1")
    assert kern.signals == ("alpha", "phi", "delta_e_lp", "qbar", "V")
    # the older choices stay as they were
    assert R.FlightPathRegressors(P).delta_e_signal == "delta_e"
    assert R.FlightPathRegressors(P, 0.2).delta_e_signal is None


def test_default_and_previous_designs():
    new, old = study.AHVSettings(), study.AHVSettings.previous()
    assert (old.k_Q, old.k_alpha, old.k_gamma, old.k_h, old.k_hi) == \
        (2.0, 2.0, 0.3, 0.6, 0.0)
    assert old.delta_e_lowpass is None and old.alpha_protection is None
    assert old.h_omega == 0.1 and old.filters["alpha"][0] == 20.0
    assert new.delta_e_lowpass == 0.2 and new.alpha_protection is not None
    assert (new.drag_reads, old.drag_reads) == ("delta_e_lp", "delta_e")
    assert study.AHVSettings.previous(k_Q=3.0).k_Q == 3.0
    names = lambda loop: [b.name for b in loop.syslist]   # noqa: E731
    assert old.throttle_protection is None
    assert new.throttle_protection is not None
    added = {"elevator_lowpass", "alpha_protection", "throttle_protection"}
    loop = study.ahv_closed_loop("sigma", new, "rigid")
    assert added <= set(names(loop))
    assert not added & set(names(study.ahv_closed_loop("sigma", old,
                                                        "rigid")))
    # the φ filter reads the protected command, the protection the speed
    # step's command, the actuator's throttle and the Q step's desired
    # elevator
    filt = next(b for b in loop.syslist if b.name == "phi_filter")
    prot = next(b for b in loop.syslist if b.name == "throttle_protection")
    assert filt.input_labels == ["phi_cdp"]
    assert prot.input_labels == ["phi_cd", "phi", "delta_e_cd"]


def test_command_filter_damping_from_the_settings():
    # δe filter of the default design: ω = 100 rad/s, ζ = 0.5, so away
    # from its limits δe_c'' = ω²(δe_cd − δe_c) − 2ζω δe_c', poles
    # −ζω ± jω√(1 − ζ²); a 4-tuple keeps ζ = 1 (a double pole at −ω)
    import control as ct
    new, old = study.AHVSettings(), study.AHVSettings.previous()
    assert new.filters["delta_e"][0] == 100.0
    assert new.filters["delta_e"][4] == 0.5
    for s, want in ((new, np.roots([1.0, 100.0, 100.0 ** 2])),
                    (old, np.array([-40.0, -40.0]))):
        loop = study.ahv_closed_loop("sigma", s, "rigid")
        filt = next(b for b in loop.syslist if b.name == "delta_e_filter")
        lin = ct.linearize(filt, np.array([0.1, 0.0]), np.array([0.1]))
        got = np.sort_complex(np.linalg.eigvals(lin.A))
        np.testing.assert_allclose(got, np.sort_complex(want.astype(complex)),
                                   rtol=1e-6, atol=1e-6)


def test_truth_trim_start_puts_the_lowpass_on_the_trim_deflection():
    s = study.AHVSettings(uncertainty={"CM_de": -0.4})
    loop = study.ahv_closed_loop("sigma", s)
    x0, res = study.ahv_initial_state(loop, s, start="truth-trim")
    j = loop.state_labels.index("elevator_lowpass_delta_e_lp")
    assert x0[j] == res.inputs["delta_e"]
    # the weak elevator trims far from the nominal 12.3 deg
    assert np.degrees(res.inputs["delta_e"]) > 18.0


def test_hard_corners_keep_the_loop_from_their_own_trim():
    """Corners that the previous design lost (the all-negative family
    corner, ΔC_M^δe = −0.4, ΔC_M^α = +0.4) through the campaign code,
    from each vehicle's own trim, over the first 20 s (where every loss of
    the previous design happened: 1.5–3 s)."""
    draws = corner_draws()
    # every family at −0.4; C_M^δe alone at −0.4; C_M^α alone at +0.4
    cases = [0, 38, 35]
    assert set(draws[0].values()) == {-0.4}
    assert {k for k, v in draws[38].items() if v} == {"CM_de"}
    assert draws[38]["CM_de"] == -0.4 and draws[35]["CM_alpha"] == 0.4
    rows = run_chunk("ahv-corners", 0, cases, horizon=20.0)
    for r in rows:
        assert r["status"] == "ok", (r["case"], r["reason"])
        assert r["metrics"]["alpha_max_deg"] < 10.0
    # the same campaign code with the previous design loses C_M^δe = −0.4
    (old,) = run_chunk("ahv-corners", 0, [38], horizon=20.0,
                       design="previous")
    assert old["status"] == "diverged" and old["metrics"]["t_fail"] < 5.0


def test_default_removes_corner_5s_limit_cycle():
    """Corner 5 (L, M at −40 %, D, T at +40 %) from its own trim, 150 s:
    uniform-kappa settles into a limit cycle (δe > 10° peak to peak over
    the last 60 s, README), the default, with C_L^α adapting at
    κ 0.0015/s, does not and meets the Fig. 5 bounds."""
    pp = {}
    for name, make in (("default", study.AHVSettings),
                       ("uniform-kappa", study.AHVSettings.uniform_kappa)):
        s = dataclasses.replace(make(), uncertainty=corner_draws()[5])
        r = study.run_ahv("fig5", "sigma", settings=s, dt=0.05,
                          backend="auto", start="truth-trim")
        m = study.ahv_metrics(r, s)
        pp[name] = np.degrees(m["late_peak_to_peak"]["delta_e"])
        if name == "default":
            assert m["V_error"]["max_last"] <= 1.0
            assert m["h_error"]["max_last"] <= 10.0
    assert pp["default"] < 1.0 and pp["uniform-kappa"] > 10.0, pp


def test_named_designs():
    assert study.design_settings() == study.AHVSettings()
    with pytest.warns(FutureWarning):
        assert study.design_settings("previous") == \
            study.AHVSettings.previous()
    from iictrl.plants import ahv_regressors as R
    ct_names = [n for n in R.THETA_G1 + R.THETA_Q1 if "_CT_" in n]
    assert len(ct_names) == 16
    new = study.AHVSettings()
    uni = study.AHVSettings.uniform_kappa()
    # the default: uniform-kappa with the speed integral, κ_V 0.002, the
    # 16 thrust entries at 0.001, C_L^α at 0.0015, and the gains and the
    # elevator low-pass that hold the adverse vertices (k_V 0.7, k_Vi
    # 0.035, k_h 0.15, k_hi 0.016, k_Q 7, 0.2 rad/s, drag at δe_lp)
    assert (new.k_V, new.k_Vi, new.k_h, new.k_hi, new.k_Q, new.kappa) == \
        (0.7, 0.035, 0.15, 0.016, 7.0,
         {"V": 0.002, "gamma": 0.005, "Q": 0.005})
    assert new.kappa_entries == {**dict.fromkeys(ct_names, 0.001),
                                 "g_CL_alpha": 0.0015}
    assert (uni.k_Vi, uni.k_Q, uni.kappa_entries) == (0.0, 9.5, {})
    assert uni.kappa == {"V": 0.005, "gamma": 0.005, "Q": 0.005}
    # uniform-kappa keeps the caps and the altitude prefilter it was
    # measured with (24 and 26 deg, 0.047 rad/s); the default's
    # protections cap the elevator at 28 deg (one authority with
    # ahv_feasibility) and its prefilter is 0.065 rad/s (the command is
    # reached within 1 ft at 150 s)
    assert (uni.h_omega, new.h_omega) == (0.047, 0.065)
    assert np.rad2deg([uni.alpha_protection[1],
                       uni.throttle_protection[1]]).tolist() == \
        pytest.approx([24.0, 26.0])
    assert np.rad2deg([new.alpha_protection[1],
                       new.throttle_protection[1]]).tolist() == \
        pytest.approx([28.0, 28.0])
    coupled = study.AHVSettings.coupled_throttle()
    assert dataclasses.replace(
        uni, k_Vi=0.1, k_Q=8.0, kappa=new.kappa,
        kappa_entries=new.kappa_entries,
        alpha_protection=new.alpha_protection,
        throttle_protection=new.throttle_protection,
        throttle_reads=new.throttle_reads, h_omega=new.h_omega) == coupled
    # coupled-throttle, the earlier default: the default with the speed
    # step's drag at the measured δe and its gains and low-pass
    assert dataclasses.replace(
        coupled, k_V=0.7, k_Vi=0.035, k_h=0.15, k_hi=0.016, k_Q=7.0,
        delta_e_lowpass=0.2, drag_reads="delta_e_lp") == new
    with pytest.warns(FutureWarning):
        assert study.design_settings("coupled-throttle") == coupled
    # a settings object never shares the module's dicts
    assert new.kappa_entries is not study.DEFAULT_KAPPA_ENTRIES
    slow = study.AHVSettings.slow_gamma()
    # uniform-kappa with the γ step adapting ten times slower
    assert (slow.kappa["gamma"], uni.kappa["gamma"]) == (0.0005, 0.005)
    assert (slow.k_alpha, slow.k_Q) == (1.5, 9.0)
    assert slow.kappa["V"] == uni.kappa["V"] and \
        slow.kappa["Q"] == uni.kappa["Q"]
    assert dataclasses.replace(slow, k_alpha=uni.k_alpha, k_Q=uni.k_Q,
                               kappa=uni.kappa) == uni
    lift = study.AHVSettings.slow_lift_slope()
    # uniform-kappa with the γ step's ĝ entry (C_L^α) adapting 3.3x slower
    assert lift.kappa_entries == {"g_CL_alpha": 0.0015} and lift.k_Q == 8.0
    assert dataclasses.replace(lift, k_Q=uni.k_Q, kappa_entries={}) == uni
    thrust = study.AHVSettings.slow_thrust()
    # uniform-kappa with the γ and Q steps' 8 + 8 thrust entries at κ
    # 0.001 and the V step at κ 0.003
    assert thrust.kappa_entries == dict.fromkeys(ct_names, 0.001)
    assert thrust.kappa == {**uni.kappa, "V": 0.003}
    assert dataclasses.replace(thrust, kappa=uni.kappa,
                               kappa_entries={}) == uni
    assert study.AHVSettings.slow_thrust(k_V=1.6).k_V == 1.6
    prev = study.AHVSettings.previous()
    assert (prev.k_Vi, prev.kappa_entries) == (0.0, {})
    m = study.AHVSettings.margin_design()
    assert (m.k_alpha, m.k_Q, m.kappa["Q"], m.filters["alpha"][0]) == \
        (2.0, 8.0, 0.001, 3.0)
    # everything else is uniform-kappa's
    assert m.filters["delta_e"] == uni.filters["delta_e"]
    assert m.alpha_protection == uni.alpha_protection
    assert (m.k_Vi, m.kappa_entries) == (0.0, {})
    with pytest.raises(ValueError, match="design must be one of"):
        study.design_settings("robust")
    from iictrl.studies.campaign import run_campaign
    with pytest.raises(ValueError, match="design must be one of"):
        run_campaign("unused.sqlite", n=2, design="robust")


def test_throttle_protection_keeps_a_vehicle_the_loop_lost_from_nominal():
    """Case 7 of seed 0 (ΔC_M^δe = −0.34, ΔC_M^α = +0.33, ΔC_M^0 = +0.27)
    started at the nominal trim, through the campaign's RK4 batch path:
    without the throttle protection the speed loop drives φ up while the
    elevator is at +30° and the loop is lost in the first 3 s; with it
    the loop is kept and α stays below the 10° command limit."""
    from dataclasses import replace
    from iictrl.studies.campaign import case_draw
    from iictrl.backends.compiled import compile_system, simulate_batch
    T = np.arange(0.0, 4.0 + 1e-9, 0.02)
    out = {}
    for key, prot in (("with", study.AHVSettings().throttle_protection),
                      ("without", None)):
        s = replace(study.AHVSettings(), throttle_protection=prot,
                    uncertainty=case_draw("ahv-fig5", 0, 7))
        loop = study.ahv_closed_loop("sigma", s)
        x0, _ = study.ahv_initial_state(loop, s, start="nominal-trim")
        out[key] = simulate_batch(compile_system(loop), T,
                                  {"V_r": s.V0 + s.dV, "h_r": s.h0 + s.dh},
                                  x0[None, :], n=1, dt=0.01)
    assert out["without"].status[0] != "ok"
    assert out["without"].failed_at[0] < 3.0
    assert out["with"].status[0] == "ok"
    kept = out["with"].response(0)
    assert np.rad2deg(kept.outputs["alpha"].max()) < 10.0
    # the protection acted: φ_cdp fell below the speed step's φ_cd
    cut = kept.outputs["phi_cd"] - kept.outputs["phi_cdp"]
    assert cut.max() > 0.05


def test_kappa_entries_set_single_adaptation_gains():
    """``AHVSettings.kappa_entries`` replaces the loop's κ for the named
    entries only: r_j scales with κ_j, σ_j r_j = 1/τ stays, the other
    entries keep their r."""
    from iictrl.backstepping import controller_law

    def steps(s):
        loop = study.ahv_closed_loop("sigma", s, "rigid")
        law = controller_law(next(b for b in loop.syslist
                                  if b.name == "hctrl"))
        return {st.spec.state: st for st in law.steps}

    base = study.AHVSettings(kappa_entries={})
    kq = base.kappa["Q"]
    s = dataclasses.replace(base, kappa_entries={"q_CT_0": kq / 5,
                                                 "g_CL_alpha": 1e-4})
    b, c = steps(base), steps(s)
    for state, name, kap, loop in (("Q", "q_CT_0", kq / 5, "Q"),
                                   ("gamma", "g_CL_alpha", 1e-4, "gamma")):
        j = list(b[state].estimated).index(name)
        np.testing.assert_allclose(c[state].r[j],
                                   b[state].r[j] * kap / base.kappa[loop],
                                   rtol=1e-12)
        np.testing.assert_allclose(c[state].r * c[state].sigma,
                                   1.0 / base.tau[loop], rtol=1e-12)
        others = np.arange(len(b[state].r)) != j
        np.testing.assert_array_equal(c[state].r[others],
                                      b[state].r[others])
    with pytest.raises(ValueError, match="kappa_entries: no estimated "
                                         "parameter named"):
        study.ahv_closed_loop("sigma", dataclasses.replace(
            base, kappa_entries={"q_CT_9": 0.001}), "rigid")


def test_the_papers_elevator_lift_in_phi_gamma1_is_selectable():
    """delta_e_lowpass=math.inf: φ_γ1 reads the measured δe itself, as the
    paper's (44), without a low-pass block (issue 35). With today's gains
    the frozen loop at the nominal trim is then stable (it had a +16 to
    +19 1/s pole with the earlier designs' gains): its largest real part
    over the non-zero modes equals the low-passed design's."""
    import math

    from iictrl.margins import frozen_loop
    worst = {}
    for lp in (math.inf, 0.2):
        # the speed step reads the measured δe in both, the paper's (37)
        # (drag_reads='delta_e_lp' needs the low-pass block)
        s = dataclasses.replace(study.AHVSettings(), uncertainty={},
                                delta_e_lowpass=lp, drag_reads="delta_e")
        sys = study.ahv_closed_loop("sigma", s, plant="rigid")
        names = [b.name for b in sys.syslist]
        h = next(b for b in sys.syslist if b.name == "hctrl")
        if lp == math.inf:
            assert "elevator_lowpass" not in names
            assert "delta_e" in h.input_labels
            assert "delta_e_lp" not in h.input_labels
        else:
            assert "elevator_lowpass" in names
            assert "delta_e_lp" in h.input_labels
        x0, _ = study.ahv_initial_state(sys, s)
        u0 = np.zeros(sys.ninputs)
        u0[sys.input_labels.index("V_r")] = s.V0
        u0[sys.input_labels.index("h_r")] = s.h0
        fr, xo, uo = frozen_loop(sys, x0, u0, "integrators")
        ev = np.linalg.eigvals(np.asarray(fr.linearize(xo, uo).A))
        worst[lp] = float(ev[np.abs(ev) > 1e-7].real.max())
    assert worst[math.inf] < 0
    assert worst[math.inf] == pytest.approx(worst[0.2], rel=1e-3)
    # without the low-pass block there is no δe_lp for the speed step
    with pytest.raises(ValueError, match="drag_reads='delta_e_lp' needs"):
        study.ahv_closed_loop("sigma", dataclasses.replace(
            study.AHVSettings(), delta_e_lowpass=math.inf), plant="rigid")
