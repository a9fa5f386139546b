"""Robust modifications of the adaptive law and the Lyapunov baseline
(issue 7, first part): each formula against the equation written out."""

import importlib.util

import numpy as np
import pytest

import iictrl
from iictrl.adaptive import (DeadZone, EModification, Projection,
                             ResolvedLaw, SwitchingSigma, adaptive_rate,
                             ii_theta_hat_rate)
from iictrl.backstepping import controller_law
from iictrl.backends.compiled import compile_system
from iictrl.studies.mds import ESTIMATES, MDSSettings, mds_closed_loop

NAMES = ("a", "b", "c")


@pytest.fixture
def data(rng):
    return dict(r=rng.uniform(0.1, 2, 3), sigma=rng.uniform(0, 1, 3),
                theta_c=rng.normal(size=3), Phi=rng.normal(size=3),
                coupling=rng.normal(), xbar=rng.normal(),
                theta_est=rng.normal(size=3) * 3,
                theta_hat=rng.normal(size=3))


def _rate(mod, d, estimator="ii"):
    law = ResolvedLaw(mod, estimator, NAMES, "test")
    return adaptive_rate(law, d["r"], d["sigma"], d["theta_c"], d["Phi"],
                         d["coupling"], d["xbar"], d["theta_est"],
                         d["theta_hat"])


def test_the_default_is_the_paper_law_bit_for_bit(data):
    d = data
    ref = ii_theta_hat_rate(d["r"], d["Phi"], d["coupling"], d["sigma"],
                            d["theta_est"], d["theta_c"])
    np.testing.assert_array_equal(_rate(None, d), ref)
    # written out: r Φ (k x̄ + …) − r σ (θ̂ + β − θ0)
    np.testing.assert_allclose(ref, d["r"] * d["Phi"] * d["coupling"]
                               - d["r"] * d["sigma"]
                               * (d["theta_est"] - d["theta_c"]))


def test_switching_sigma(data):
    d = data
    M0 = np.array([0.5, 1.0, 2.0])
    dist = d["theta_est"] - d["theta_c"]
    s = np.array([0.0 if abs(x) <= m else (abs(x) / m - 1 if abs(x) <= 2 * m
                                           else 1.0) for x, m in zip(dist,
                                                                     M0)])
    expected = d["r"] * d["Phi"] * d["coupling"] - d["r"] * d["sigma"] * s \
        * dist
    np.testing.assert_allclose(_rate(SwitchingSigma(M0), d), expected,
                               rtol=1e-14)


def test_e_modification(data):
    d = data
    expected = d["r"] * d["Phi"] * d["coupling"] - d["r"] * d["sigma"] \
        * abs(d["xbar"]) * (d["theta_est"] - d["theta_c"])
    np.testing.assert_allclose(_rate(EModification(), d), expected,
                               rtol=1e-14)


@pytest.mark.parametrize("e0,factor", [(10.0, 0.0), (1e-9, 1.0)])
def test_dead_zone(data, e0, factor):
    d = data
    leak = d["r"] * d["sigma"] * (d["theta_est"] - d["theta_c"])
    expected = factor * d["r"] * d["Phi"] * d["coupling"] - leak
    np.testing.assert_allclose(_rate(DeadZone(e0), d), expected, rtol=1e-14)
    # inside the ramp: |x̄| = 1.5 e0 gives half the gradient
    d2 = dict(d, xbar=1.5)
    np.testing.assert_allclose(
        _rate(DeadZone(1.0), d2),
        0.5 * d["r"] * d["Phi"] * d["coupling"] - leak, rtol=1e-14)


def test_projection_scales_outward_rates_only(data):
    d = dict(data)
    lo, hi, eps = np.array([-1.0, -1, -1]), np.array([1.0, 1, 1]), 0.1
    d["theta_hat"] = np.array([0.0, 0.99, -0.99])
    free = _rate(None, d)
    got = _rate(Projection(lo, hi, eps), d)
    f = ((1 + eps) * d["theta_hat"] ** 2 - 1) / eps
    for j in range(3):
        if f[j] > 0 and free[j] * d["theta_hat"][j] > 0:
            assert got[j] == pytest.approx(free[j] * (1 - f[j]), rel=1e-14)
        else:
            assert got[j] == free[j]
    assert got[0] == free[0]                      # well inside: untouched


def test_lyapunov_baseline_has_no_beta_and_the_gradient_r_phi_xbar(data):
    d = data
    expected = d["r"] * d["Phi"] * d["xbar"] - d["r"] * d["sigma"] \
        * (d["theta_est"] - d["theta_c"])
    np.testing.assert_allclose(_rate(None, d, "lyapunov"), expected,
                               rtol=1e-14)
    s = MDSSettings()
    ctrl = iictrl.ii_controller(iictrl.mds_strict_feedback_model(), [
        iictrl.StepGains(k=s.k1),
        iictrl.StepGains(k=s.k2, r=s.r, sigma=s.sigma, theta_c=s.theta_c,
                         theta_hat0=s.theta_hat0, estimator="lyapunov")])
    law = controller_law(ctrl)
    x = np.array([1.0, 0.9, 0.8, 1.5, 0.01, -0.02])
    u = np.zeros(ctrl.ninputs)
    names = list(ctrl.input_labels)
    for name, val in dict(x1=0.3, x2=0.2, u_c=0.5, x_d=0.4, x_d_dot=0.1,
                          x2_c=0.25, x2_c_dot=0.05).items():
        u[names.index(name)] = val
    step = law.evaluate(0.0, x, u)[1]
    np.testing.assert_array_equal(step["beta"], 0.0)
    np.testing.assert_array_equal(step["theta_est"], x[:4])
    dx = ctrl.dynamics(0.0, x, u)
    Phi = step["Phi"][law.steps[1].mask]
    np.testing.assert_allclose(dx[:4], np.array(s.r) * Phi * step["xbar"]
                               - np.array(s.r) * np.array(s.sigma)
                               * (x[:4] - np.array(s.theta_c)), rtol=1e-13)


def test_bad_modifications_name_the_problem():
    with pytest.raises(ValueError, match="at most one of each kind"):
        iictrl.StepGains(k=2, modification=(SwitchingSigma(1.0),
                                            EModification()))
    with pytest.raises(TypeError, match="modification: each must be"):
        iictrl.StepGains(k=2, modification="e-mod")
    with pytest.raises(ValueError, match="estimator must be one of"):
        iictrl.StepGains(k=2, estimator="gradient")
    with pytest.raises(ValueError, match="lower < upper"):
        ResolvedLaw(Projection(1.0, 0.0), "ii", NAMES, "step 2")
    with pytest.raises(ValueError, match="DeadZone.e0"):
        ResolvedLaw(DeadZone(0.0), "ii", NAMES, "step 2")
    with pytest.raises(ValueError, match="SwitchingSigma.M0"):
        ResolvedLaw(SwitchingSigma(-1.0), "ii", NAMES, "step 2")


def _mds_loop(modification, estimator="ii"):
    s = MDSSettings()
    loop = mds_closed_loop("sigma", s)
    ctrl = iictrl.ii_controller(iictrl.mds_strict_feedback_model(), [
        iictrl.StepGains(k=s.k1),
        iictrl.StepGains(k=s.k2, r=s.r, sigma=s.sigma, theta_c=s.theta_c,
                         theta_hat0=s.theta_hat0, g_min=s.g_min,
                         modification=modification, estimator=estimator)])
    blocks = [ctrl if b.name == "ctrl" else b for b in loop.syslist]
    return iictrl.wiring.rebuild(loop, blocks)


@pytest.mark.parametrize("mod,est", [
    (SwitchingSigma(0.5), "ii"), (EModification(), "ii"),
    (DeadZone(0.01), "ii"),
    (Projection([-2, -2, -2, 0.05], [2, 2, 2, 3]), "ii"),
    (None, "lyapunov")])
def test_batched_law_equals_the_scalar_law(mod, est, rng):
    loop = _mds_loop(mod, est)
    cs = compile_system(loop)
    x0 = iictrl.initial_state(loop)
    X = x0[:, None] + 0.2 * rng.standard_normal((x0.size, 5))
    X[loop.state_labels.index("ctrl_thetahat_inv_m")] = rng.uniform(
        0.1, 2.5, 5)
    U = np.array([1.0, 0.3])[:, None] * np.ones(5)
    D = cs.dynamics(0.0, X, U)
    for k in range(5):
        np.testing.assert_allclose(D[:, k], loop.dynamics(0.0, X[:, k],
                                                          U[:, k]),
                                   rtol=1e-13, atol=1e-13)


@pytest.mark.slow
def test_projection_keeps_the_integrators_in_their_box():
    """Fig. 3 noise (x3), 3 s. Without projection θ̂ leaves the box (the
    d/m estimate falls to −0.11, 1/m to 1.83); with it, every θ̂ stays
    inside."""
    from iictrl.studies.mds import mds_noise
    lo = np.array([0.8, 0.8, 0.5, 1.9])
    hi = np.array([1.2, 1.2, 1.5, 2.1])
    s = MDSSettings()
    T, D = mds_noise(0, s, horizon=3.0)
    idx = None
    out = {}
    for name, mod in (("free", None), ("projected", Projection(lo, hi,
                                                                0.1))):
        loop = _mds_loop(mod)
        idx = [loop.state_labels.index(f"ctrl_thetahat_{p}")
               for p in ("kp_m", "kv_m", "d_m", "inv_m")]
        res = iictrl.simulate_batch(loop, T, {"r": 1.0, "Delta": D * 3},
                                    dt=2.5e-4)
        assert res.status == ["ok"]
        out[name] = res.states[0][idx]
    free, proj = out["free"], out["projected"]
    assert np.any(free < lo[:, None]) or np.any(free > hi[:, None])
    assert np.all(proj >= lo[:, None] - 1e-9)
    assert np.all(proj <= hi[:, None] + 1e-9)


@pytest.mark.slow
def test_compare_mds_runs_every_law_on_the_same_seeds(capsys):
    """Two seeds, 11 s: every law reports its metrics; the paper's law
    equals a run of the study's own loop; the CLI prints the table."""
    from iictrl.cli import main
    from iictrl.studies.compare import LAWS, compare_mds, mds_law_loop
    out = compare_mds(laws=("ii-sigma", "lyap-sigma"), seeds=2, horizon=11.0)
    assert set(out["laws"]) == {"ii-sigma", "lyap-sigma"}
    for m in out["laws"].values():
        assert m["lost"] == [] and m["rms_error"]["median"] > 0
        assert m["rms_error"]["p90"] >= m["rms_error"]["median"]
    if importlib.util.find_spec("numba"):
        # the numba batch: the same runs, to rounding
        nb = compare_mds(laws=("ii-sigma",), seeds=2, horizon=11.0,
                         backend="numba")["laws"]["ii-sigma"]
        for key in ("rms_error", "max_error", "tv_u_c", "drift"):
            assert nb[key]["median"] == pytest.approx(
                out["laws"]["ii-sigma"][key]["median"], rel=1e-9)
    a = mds_law_loop("ii-sigma")
    b = mds_closed_loop("sigma")
    x0 = iictrl.initial_state(b)
    np.testing.assert_array_equal(a.dynamics(0.0, x0, [1.0, 0.2]),
                                  b.dynamics(0.0, x0, [1.0, 0.2]))
    assert len(LAWS) == 8
    with pytest.raises(ValueError, match="law must be one of"):
        mds_law_loop("bogus")
    assert main(["compare", "--seeds", "1"]) == 2
    assert "--seeds must be >= 2" in capsys.readouterr().err


def test_theorem1_bound_holds_along_a_bounded_disturbance_run():
    """Δ = 0.5 + sin(2t) N for 60 s: W(t) of the proof stays below the
    ultimate bound W0 = M/α of (29), with M and α written out here; the
    inequality Ẇ <= −αW + M itself fails only briefly (the proof drops
    rΦ̇x̄), at under 1 % of the samples."""
    from iictrl.studies.compare import theorem1_mds
    s = MDSSettings()
    out = theorem1_mds(s)
    theta = np.array([0.2, 0.2, 0.2, 0.2])          # k_p/m, k_v/m, d/m, 1/m
    M = 0.5 / 5 * np.sum(np.array(s.sigma) * theta ** 2) \
        + 0.5 * (1 / 5 + 1) * (1.5 / 5) ** 2
    alpha = min(10 - 1, 5 - 1, 0.01 * 0.1)
    assert out["M"] == pytest.approx(M, rel=1e-12)
    assert out["alpha"] == pytest.approx(alpha, rel=1e-12)
    assert out["W0"] == pytest.approx(M / alpha, rel=1e-12)
    assert out["stays_below"] and out["W_max"] <= out["W0"]
    assert out["W_final"] < out["W_initial"]
    assert out["violation_fraction"] < 0.01


@pytest.mark.slow
def test_reweighted_theorem1_bound_holds_below_k_equal_one():
    """The re-derived constants (StepGains, Notes) written out by hand:
    α = min(k_j/2, min σ_l r_l), M = ½k⁻¹Σσ_l(θ_l − θ0_l)² + 2k⁻¹η²; at
    k = (0.8, 0.6) /s, below the paper's k_j > 1, W stays below M/α and
    Ẇ <= −αW + M fails only briefly at the start (the dropped rΦ̇x̄)."""
    import dataclasses
    from iictrl.studies.compare import theorem1_mds
    s = dataclasses.replace(MDSSettings(), k1=0.8, k2=0.6)
    out = theorem1_mds(s, bound="weighted")
    theta = np.array([0.2, 0.2, 0.2, 0.2])
    M = 0.5 / 0.6 * np.sum(np.array(s.sigma) * theta ** 2) \
        + 2.0 / 0.6 * (1.5 / 5) ** 2
    alpha = min(0.8 / 2, 0.6 / 2, 0.01 * 0.1)
    assert out["M"] == pytest.approx(M, rel=1e-12)
    assert out["alpha"] == pytest.approx(alpha, rel=1e-12)
    assert out["stays_below"] and out["W_max"] <= out["W0"]
    assert out["W_final"] < out["W_initial"]
    assert out["violation_fraction"] < 0.01
    assert out["violation_last_time"] < 5.0
    with pytest.raises(ValueError, match="bound must be"):
        theorem1_mds(s, bound="tight")


@pytest.mark.slow
def test_bounded_disturbance_pure_law_drifts_and_sigma_law_does_not():
    """Δ = 0.5 + 2 sin(0.5 t) N with the constant reference, 900 s: the
    pure I&I law's k_v/m estimate falls linearly over the second half (a
    drift of -4e-4 /s measured), while every σ-law estimate has settled
    (|slope| ~1e-6 /s). Same loop, same disturbance, σ the only
    difference."""
    from iictrl.studies.compare import disturbance_mds
    sig = disturbance_mds("ii-sigma", horizon=900.0)
    pure = disturbance_mds("ii-pure", horizon=900.0)
    assert sig["status"] == pure["status"] == "ok"
    assert pure["estimates_summary"]["est_kv_m"]["slope"] < -2e-4
    assert sig["max_slope"] < 1e-5
    assert pure["drift"] > 3 * sig["drift"]
    # the disturbance is bounded by |offset| + amplitude
    assert sig["amplitude"] + abs(sig["offset"]) == 2.5
    assert set(sig["estimates"]) == set(ESTIMATES)
    assert len(sig["time"]) == len(sig["estimates"]["est_kv_m"])


def test_ahv_laws_carry_their_modification_to_every_adaptive_step():
    """ahv_law_loop: the documented per-step settings reach the
    controllers (switching M0 = 0.4|θ0|, e-mod σ/e_ref, dead zone
    0.1 e_ref, projection θ0 ± 0.6|θ0|, Lyapunov estimator)."""
    import warnings
    from iictrl.backstepping import find_law
    from iictrl.studies.compare import LAWS, ahv_law_loop
    from iictrl.studies import ahv as study
    s = study.AHVSettings()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        base = {b.name: find_law(b) for b in ahv_law_loop("ii-sigma",
                                                          s).syslist}
        for name in LAWS:
            laws = {b.name: find_law(b) for b in ahv_law_loop(name,
                                                              s).syslist}
            for ctrl in ("vctrl", "hctrl"):
                for st, st0 in zip(laws[ctrl].steps, base[ctrl].steps):
                    if st.nest == 0:
                        continue
                    loop = st.spec.state
                    e_ref = s.e_ref[loop]
                    th0 = st0.theta_c
                    lw = st.law
                    assert lw.estimator == ("lyapunov" if name.startswith(
                        "lyap") else "ii")
                    if name.endswith("pure"):
                        assert np.all(st.sigma == 0)
                    elif name == "ii-emod":
                        assert lw.leak == "e"
                        np.testing.assert_allclose(st.sigma,
                                                   st0.sigma / e_ref)
                    else:
                        np.testing.assert_array_equal(st.sigma, st0.sigma)
                    if name == "ii-switching":
                        np.testing.assert_allclose(lw.M0, 0.4 * np.abs(th0))
                    if name == "ii-deadzone":
                        assert lw.e0 == pytest.approx(0.1 * e_ref)
                    if name == "ii-projection":
                        c, rho, _ = lw.proj
                        np.testing.assert_allclose(c, th0)
                        np.testing.assert_allclose(rho, 0.6 * np.abs(th0))


@pytest.mark.slow
def test_compare_ahv_runs_each_law_on_the_same_draws(tmp_path):
    """One 61 s case per law (the pipe, not the statistics, so a 20 ms
    step): the stores hold the same ΔC draw and step for every law, and
    the summary has the table's fields."""
    import json
    import sqlite3
    from iictrl.studies.compare import compare_ahv, format_comparison
    out = compare_ahv(laws=("ii-sigma", "ii-projection"), n=1, seed=3,
                      scenario="ahv-fig5", horizon=61.0, dt=0.02,
                      store_dir=str(tmp_path), workers=1)
    draws = []
    for name in ("ii-sigma", "ii-projection"):
        con = sqlite3.connect(tmp_path / f"{name}.sqlite")
        draws.append(con.execute("SELECT draw FROM cases").fetchall())
        meta = dict(con.execute("SELECT key, value FROM meta"))
        con.close()
        assert ("law" in meta) == (name != "ii-sigma")
        assert json.loads(meta["dt"]) == 0.02
        m = out["laws"][name]
        assert 0 <= m["tracking_rate"] <= m["success_rate"] <= 1
        assert sum(m["status"].values()) == 1
    assert draws[0] == draws[1] and json.loads(draws[0][0][0])
    text = "\n".join(format_comparison({"montecarlo": out}))
    assert "ii-projection" in text and "AHV, ahv-fig5" in text


@pytest.mark.slow
def test_compare_mds_is_a_campaign_with_the_direct_numbers(tmp_path):
    """compare_mds runs on the campaign machinery (an MDSNoiseCampaign per
    law, its store kept with store_dir): its numbers are those of one
    direct simulate_batch of the seeds' noise, metrics written out here,
    bit for bit; a kept store is read again, not rerun."""
    from iictrl.studies.compare import ESTIMATES, compare_mds, mds_law_loop
    from iictrl.studies.mds import MDSSettings, mds_noise
    s = MDSSettings()
    out = compare_mds(laws=("ii-sigma",), seeds=2, horizon=10.5,
                      store_dir=tmp_path)["laws"]["ii-sigma"]
    T, _ = mds_noise(0, s, horizon=10.5)
    noise = np.array([mds_noise(k, s, horizon=10.5)[1] for k in range(2)])
    rec = ["x1", "x_d", "u_c"] + list(ESTIMATES)
    res = iictrl.simulate_batch(mds_law_loop("ii-sigma", s), T,
                                {"r": s.reference, "Delta": noise}, dt=1e-3,
                                record_states=False, outputs=rec)
    rms, finals = [], []
    for k in range(2):
        y = dict(zip(rec, res.outputs[k]))
        e = (y["x1"] - y["x_d"])[T >= 5.0]
        rms.append(float(np.sqrt(np.mean(e ** 2))))
        finals.append([y[p][-1] for p in ESTIMATES])
    assert out["rms_error"]["median"] == float(np.median(rms))
    assert out["final_spread"] == float(np.max(np.std(finals, axis=0)))
    assert out["lost"] == []
    store = tmp_path / "mds-noise-ii-sigma.sqlite"
    before = store.stat().st_mtime_ns
    again = compare_mds(laws=("ii-sigma",), seeds=2, horizon=10.5,
                        store_dir=tmp_path)["laws"]["ii-sigma"]
    assert again == out and store.stat().st_mtime_ns == before
