"""AHV trim and open-loop analysis: acceptance criteria of the model issue."""

import json

import numpy as np
import pytest
import scipy.optimize as so

import iictrl
from iictrl.cli import main
from iictrl.plants.ahv_openloop import linearize_trim, open_loop_analysis
from iictrl.plants.ahv_params import AHVParameters, ETA0

V0, H0 = 7846.4, 85000.0


def _independent_rigid_forces(V, h, a, phi, de):
    """L, D, T, M of (36a–e) from ahv-data.md's formulas, by hand."""
    qbar0 = 0.5 * 6.7429e-5 * 7846.4 ** 2
    b = [-3.7693e5, -3.7225e4, 2.6814e4, -1.7277e4, 3.5542e4, -2.4216e3,
         6.3785e3, -1.0090e2]
    rho = 6.7429e-5 * np.exp(-(h - 85000.0) / 21358.8)
    qb = 0.5 * rho * V ** 2
    L = qb * 17 * (4.6773 * a + 0.76224 * de - 0.018714)
    D = qb * 17 * (5.8224 * a ** 2 - 0.045315 * a + 0.81993 * de ** 2
                   + 2.7699e-4 * de + 0.010131)
    # paper's dimensionless thrust, C_T = β/(q̄0 S)
    T = qb / qbar0 * ((b[0] * phi + b[1]) * a ** 3
                      + (b[2] * phi + b[3]) * a ** 2
                      + (b[4] * phi + b[5]) * a + (b[6] * phi + b[7]))
    M = 8.36 * T + qb * 17 * 17 * (6.2926 * a ** 2 + 2.1335 * a
                                   + 0.18979 - 1.2897 * de)
    return L, D, T, M


def _independent_rigid_trim(V, h):
    """Level-flight trim of (36a–e) from ahv-data.md's formulas, by hand."""
    def eqs(z):
        a, phi, de = z
        L, D, T, M = _independent_rigid_forces(V, h, a, phi, de)
        return [(T * np.cos(a) - D) / 300,
                (L + T * np.sin(a)) / (300 * V) - 32.17 / V, M / 5e5]

    return so.fsolve(eqs, [0.02, 0.3, 0.2], xtol=1e-13)


def test_trim_at_throttle_is_the_pitch_trim_at_a_held_throttle():
    """trim_at_throttle: γ̇ = Q̇ = 0 at the held φ (α, δe solved by hand
    from (36b), (36e)), and its acceleration is (36a)'s V̇ = (T cos α −
    D)/m there; at full throttle the elevator re-trims for the thrust's
    nose-up moment, so it gives less than full throttle with the level
    trim's α and δe held (the elevator's drag)."""
    m, g = 300.0, 32.17

    def eqs(z, phi):
        a, de = z
        L, D, T, M = _independent_rigid_forces(V0, H0, a, phi, de)
        return [(L + T * np.sin(a)) / (m * V0) - g / V0, M / 5e5]

    level = iictrl.trim(iictrl.ahv_rigid(), V0, H0)
    for phi in (0.5, 1.2):
        res = iictrl.trim_at_throttle(iictrl.ahv_rigid(), V0, H0, phi)
        a, de = so.fsolve(eqs, [0.02, 0.2], args=(phi,), xtol=1e-13)
        assert res.inputs["phi"] == phi
        assert res.states["alpha"] == pytest.approx(a, rel=1e-8)
        assert res.inputs["delta_e"] == pytest.approx(de, rel=1e-8)
        L, D, T, M = _independent_rigid_forces(V0, H0, a, phi, de)
        assert res.acceleration == pytest.approx(
            (T * np.cos(a) - D) / m, rel=1e-7)
        assert "V" not in res.residuals and res.residual < 1e-8
    # the trim's own throttle gives V̇ = 0 and the trim's α and δe
    same = iictrl.trim_at_throttle(iictrl.ahv_rigid(), V0, H0,
                                   level.inputs["phi"])
    assert same.acceleration == pytest.approx(0.0, abs=1e-9)
    assert same.inputs["delta_e"] == pytest.approx(level.inputs["delta_e"],
                                                   rel=1e-8)
    a, de = level.states["alpha"], level.inputs["delta_e"]
    L, D, T, M = _independent_rigid_forces(V0, H0, a, 1.2, de)
    held = (T * np.cos(a) - D) / m
    assert 0.0 < res.acceleration < held
    assert res.inputs["delta_e"] > de      # nose-up thrust moment trimmed
    with pytest.raises(ValueError, match="phi must be a finite number > 0"):
        iictrl.trim_at_throttle(iictrl.ahv_rigid(), V0, H0, -0.1)


def test_rigid_nominal_trim_agrees_with_independent_computation():
    res = iictrl.trim(iictrl.ahv_rigid(), V0, H0)
    alpha, phi, de = _independent_rigid_trim(V0, H0)
    # 4 significant figures asked; the two agree to solver precision
    assert res.states["alpha"] == pytest.approx(alpha, rel=1e-8)
    assert res.inputs["phi"] == pytest.approx(phi, rel=1e-8)
    assert res.inputs["delta_e"] == pytest.approx(de, rel=1e-8)
    assert res.states["gamma"] == 0 and res.states["Q"] == 0
    assert res.residual < 1e-8


def test_rigid_linearization_short_period_and_nonminimum_phase():
    sys = iictrl.ahv_rigid()
    ana = open_loop_analysis(linearize_trim(sys, iictrl.trim(sys, V0, H0)))
    assert len(ana["unstable_real_poles"]) == 1
    unstable = [m for m in ana["modes"] if m["stability"] == "unstable"]
    assert len(unstable) == 1 and unstable[0]["mode"] == "short period"
    assert 1.0 < ana["unstable_real_poles"][0] < 3.0
    # a right-half-plane zero of h/δe (non-minimum phase)
    assert any(z.real > 1.0 for z in ana["rhp_zeros_h_delta_e"])
    modes = [m["mode"] for m in ana["modes"]]
    assert modes.count("phugoid") == 2 and modes.count("altitude") == 1
    # the rigid linearization carries the signal names
    lin = linearize_trim(sys, iictrl.trim(sys, V0, H0))
    assert lin.state_labels == ["V", "h", "gamma", "alpha", "Q"]
    assert lin.input_labels == ["phi", "delta_e"]


@pytest.mark.parametrize("case", ["nominal", "paper"])
def test_truth_model_trim_converges(case):
    p = iictrl.calibrate_flexible()
    if case == "paper":
        p = p.with_uncertainty("paper")
    res = iictrl.trim(iictrl.ahv_flexible(p), V0, H0)
    assert res.residual < 1e-8
    for k in ("eta1_dot", "eta2_dot", "eta3_dot"):
        assert res.states[k] == 0
    if case == "nominal":
        # calibrated: the static deflection is the paper's η0
        for i, k in enumerate(("eta1", "eta2", "eta3")):
            assert res.states[k] == pytest.approx(ETA0[2 * i], rel=1e-9)
        # and the couplings move the rigid trim by a few percent at most
        rigid = iictrl.trim(iictrl.ahv_rigid(), V0, H0)
        for k in ("alpha",):
            assert abs(res.states[k] / rigid.states[k] - 1) < 0.05
        for k in ("phi", "delta_e"):
            assert abs(res.inputs[k] / rigid.inputs[k] - 1) < 0.05
    flexible_modes = [m for m in open_loop_analysis(linearize_trim(
        iictrl.ahv_flexible(p), res))["modes"]
        if m["mode"].startswith("flexible")]
    assert len(flexible_modes) == 6
    assert all(m["stability"] == "stable" for m in flexible_modes)


@pytest.mark.parametrize("V, h, match", [
    (-10.0, H0, "V must be > 0"), (V0, -1.0, "h must be > 0"),
    (np.nan, H0, "V must be a finite"), (V0, np.inf, "h must be a finite"),
])
def test_trim_rejects_bad_flight_conditions(V, h, match):
    with pytest.raises(ValueError, match=match):
        iictrl.trim(iictrl.ahv_rigid(), V, h)


def test_failed_trim_reports_residual_and_best_point():
    with pytest.raises(iictrl.TrimError, match="did not converge.*best "
                                               "point: V = 1000") as info:
        iictrl.trim(iictrl.ahv_rigid(), 1000.0, H0)
    assert info.value.residual > 1e-8
    assert set(info.value.best) >= {"alpha", "phi", "delta_e"}


def test_trim_cli_json(capsys):
    assert main(["trim", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert set(rep) >= {"trim", "residual", "poles", "zeros",
                        "unstable_real_poles", "rhp_zeros_h_delta_e"}
    assert rep["trim"]["alpha"] == pytest.approx(0.0271193, rel=1e-5)
    assert rep["residual"] < 1e-8
    assert len(rep["unstable_real_poles"]) == 1


def test_trim_cli_flexible_text_and_errors(capsys, tmp_path):
    assert main(["trim", "--model", "flexible", "--uncertainty", "paper"]) \
        == 0
    out = capsys.readouterr().out
    assert "ILLUSTRATIVE" in out and "eta1" in out
    assert main(["trim", "--V", "1000"]) == 2
    assert "did not converge" in capsys.readouterr().err
    bad = tmp_path / "p.json"
    bad.write_text('{"CL_alfa": 3}')
    assert main(["trim", "--params", str(bad)]) == 2
    assert "CL_alfa" in capsys.readouterr().err
    with pytest.raises(SystemExit) as info:
        main(["trim", "--V", "-5"])
    assert info.value.code == 2


def test_user_parameter_file_changes_the_trim(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text("CM_0 = 0.15\n")
    p = AHVParameters.load(path)
    a = iictrl.trim(iictrl.ahv_rigid(), V0, H0)
    b = iictrl.trim(iictrl.ahv_rigid(p), V0, H0)
    assert b.inputs["delta_e"] < a.inputs["delta_e"]
