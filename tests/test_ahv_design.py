"""The blocks of the AHV redesign against their equations written out by
hand: the elevator low-pass, the α protection, φ_γ1 at a named deflection
signal; the settings of the new and the previous design; and a short run
of the hard corner cases through the campaign code."""

import numpy as np
import pytest

import iictrl
from iictrl.ahv_control import alpha_protection, elevator_lowpass
from iictrl.campaign import corner_draws, run_chunk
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


def _protected(a_cd, a, de, s, hi, lo):
    # α_cd,p = min(max(α_cd, α − (δe − δe_lower)/s), α + (δe_upper − δe)/s)
    upper = a + (hi - de) / s
    lower = a - (de - lo) / s
    return min(max(a_cd, lower), upper)


def test_alpha_protection_is_the_authority_limit(rng):
    s, hi, lo = 4.0, np.deg2rad(24.0), np.deg2rad(-25.0)
    blk = alpha_protection(s, hi, lo)
    assert blk.input_labels == ["alpha_cd", "alpha", "delta_e"]
    assert blk.output_labels == ["alpha_cdp"]
    hits = {"upper": 0, "lower": 0, "free": 0}
    for _ in range(300):
        a_cd = rng.uniform(-0.2, 0.3)
        a = rng.uniform(-0.05, 0.1)
        de = rng.uniform(-0.5, 0.5)
        want = _protected(a_cd, a, de, s, hi, lo)
        got = blk.output(0.0, [], [a_cd, a, de])[0]
        assert got == pytest.approx(want, rel=1e-14, abs=1e-16)
        key = "free" if want == a_cd else (
            "upper" if want < a_cd else "lower")
        hits[key] += 1
    # every branch of the limit was exercised
    assert min(hits.values()) > 10


def test_alpha_protection_batch_and_kernel_equal_the_block(rng):
    pytest.importorskip("numba")
    from iictrl import kernels
    s, hi, lo = 3.0, 0.4, -0.4
    blk = alpha_protection(s, hi, lo)
    U = np.vstack([rng.uniform(-0.2, 0.3, 50), rng.uniform(-0.05, 0.1, 50),
                   rng.uniform(-0.5, 0.5, 50)])
    batch = blk.outfcn(0.0, np.zeros((0, 50)), U, {})[0]
    p = np.array([s, hi, lo])
    for k in range(50):
        one = blk.output(0.0, [], U[:, k])[0]
        assert batch[k] == one
        assert kernels.alpha_protection_output(0.0, np.zeros(0), U[:, k],
                                               p)[0] == one


def test_alpha_protection_rejects_bad_limits():
    with pytest.raises(ValueError, match="slope"):
        alpha_protection(0.0, 0.4, -0.4)
    with pytest.raises(ValueError, match="delta_e_lower"):
        alpha_protection(4.0, 0.1, 0.2)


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
    assert new.delta_e_lowpass == 0.5 and new.alpha_protection is not None
    assert study.AHVSettings.previous(k_Q=3.0).k_Q == 3.0
    names = lambda loop: [b.name for b in loop.syslist]   # noqa: E731
    assert {"elevator_lowpass", "alpha_protection"} <= set(
        names(study.ahv_closed_loop("sigma", new, "rigid")))
    assert not {"elevator_lowpass", "alpha_protection"} & set(
        names(study.ahv_closed_loop("sigma", old, "rigid")))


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


def test_named_designs():
    assert study.design_settings() == study.AHVSettings()
    assert study.design_settings("previous") == study.AHVSettings.previous()
    m = study.design_settings("margins")
    assert (m.k_alpha, m.k_Q, m.kappa["Q"], m.filters["alpha"][0]) == \
        (2.0, 8.0, 0.001, 3.0)
    # everything else is the default design's
    assert m.filters["delta_e"] == study.AHVSettings().filters["delta_e"]
    assert m.alpha_protection == study.AHVSettings().alpha_protection
    with pytest.raises(ValueError, match="design must be one of"):
        study.design_settings("robust")
    from iictrl.campaign import run_campaign
    with pytest.raises(ValueError, match="design must be one of"):
        run_campaign("unused.sqlite", n=2, design="robust")
