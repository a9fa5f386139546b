"""AHV models: parameters, regressors (37)/(44), truth model, actuators."""

import dataclasses

import numpy as np
import pytest

import iictrl
from iictrl.plants.ahv import ahv_forces, RIGID_STATES
from iictrl.plants.ahv_params import (AHVParameters, COEFFICIENT_FAMILIES,
                                      PAPER_HARD_CASE, THRUST_COEFFICIENTS)
from iictrl.plants import ahv_regressors as R

V0, H0 = 7846.4, 85000.0


def _random_point(rng):
    return dict(V=rng.uniform(6000, 9500), h=rng.uniform(7e4, 1e5),
                gamma=rng.uniform(-0.05, 0.05), alpha=rng.uniform(-0.05, 0.1),
                Q=rng.uniform(-0.05, 0.05), phi=rng.uniform(0.05, 1.2),
                delta_e=rng.uniform(-0.5, 0.5))


def test_thrust_coefficients_are_beta_over_qbar0_S():
    p = AHVParameters()
    qbar0 = 0.5 * 6.7429e-5 * 7846.4 ** 2
    assert p.qbar_ref == pytest.approx(2075.667, abs=1e-3)
    for name, beta in THRUST_COEFFICIENTS.items():
        assert p.coefficient(name) == pytest.approx(
            getattr(p, beta) / (qbar0 * 17.0), rel=1e-12)
    # the rounded values of ahv-data.md
    table = {"CT_phi_a3": -10.682, "CT_phi_a2": 0.759898,
             "CT_phi_a1": 1.00725, "CT_phi": 0.180764, "CT_3": -1.05494,
             "CT_2": -0.489623, "CT_1": -0.0686271, "CT_0": -0.00285946}
    for name, val in table.items():
        assert p.coefficient(name) == pytest.approx(val, rel=5e-6)


def test_dimensionless_thrust_equals_parker_fit_at_nominal_condition(rng):
    p = AHVParameters()
    for _ in range(5):
        a, phi = rng.uniform(-0.05, 0.1), rng.uniform(0.05, 1.2)
        b = [getattr(p, f"beta{j}") for j in range(1, 9)]
        parker = ((b[0] * phi + b[1]) * a ** 3 + (b[2] * phi + b[3]) * a ** 2
                  + (b[4] * phi + b[5]) * a + (b[6] * phi + b[7]))
        _, _, _, T, _ = ahv_forces(V0, H0, a, phi, 0.0, p)
        assert T == pytest.approx(parker, rel=1e-12)


def test_uncertainty_by_family_and_name():
    p = AHVParameters()
    q = p.with_uncertainty("paper")
    for fam, delta in PAPER_HARD_CASE.items():
        for name in COEFFICIENT_FAMILIES[fam]:
            if p.coefficient(name) != 0:
                assert q.coefficient(name) == pytest.approx(
                    p.coefficient(name) * (1 + delta), rel=1e-14)
    r = p.with_uncertainty({"L": 0.1, "CL_alpha": -0.2}, M=0.3)
    assert r.coefficient("CL_alpha") == pytest.approx(p.CL_alpha * 0.8)
    assert r.coefficient("CL_0") == pytest.approx(p.CL_0 * 1.1)
    assert r.coefficient("CM_de") == pytest.approx(p.CM_de * 1.3)
    assert r.coefficient("CD_0") == p.CD_0
    with pytest.raises(ValueError, match="unknown coefficient or family"):
        p.with_uncertainty({"CX": 0.1})
    with pytest.raises(ValueError, match=r"must be in \(-1, 10\]"):
        p.with_uncertainty(L=-1.0)
    with pytest.raises(ValueError, match="unknown case"):
        p.with_uncertainty("worst")


def _rates(p, pt):
    sys = iictrl.ahv_rigid(p)
    x = [pt[n] for n in RIGID_STATES]
    u = [pt["phi"], pt["delta_e"]]
    dx = sys.dynamics(0.0, x, u)
    y = dict(zip(sys.output_labels, sys.output(0.0, x, u)))
    return dict(zip(RIGID_STATES, dx)), y


@pytest.mark.parametrize("case", ["nominal", "paper", "random"])
def test_regressors_reproduce_the_rigid_model(rng, case):
    """θᵀφ = V̇ + g sin γ, γ̇ + g cos γ / V, Q̇ (1e-12 relative)."""
    p = AHVParameters()
    if case == "paper":
        p = p.with_uncertainty("paper")
    elif case == "random":
        p = p.with_uncertainty({n: rng.uniform(-0.4, 0.4)
                                for n in p.coefficient_names()})
    theta = R.true_theta(p)
    vel, fpa, pitch = (R.VelocityRegressors(p), R.FlightPathRegressors(p),
                       R.PitchRegressors(p))
    for _ in range(20):
        pt = _random_point(rng)
        d, y = _rates(p, pt)
        s = {**pt, "qbar": y["qbar"]}
        tv1 = np.array([theta[n] for n in R.THETA_V1])
        tv2 = np.array([theta[n] for n in R.THETA_V2])
        lhs = tv1 @ vel.phi1(s) + (tv2 @ vel.phi2(s)) * pt["phi"]
        assert lhs == pytest.approx(d["V"] + p.g * np.sin(pt["gamma"]),
                                    rel=1e-12, abs=1e-12)
        tg1 = np.array([theta[n] for n in R.THETA_G1])
        lhs = tg1 @ fpa.phi1(s) + theta["g_CL_alpha"] * fpa.phi2(s)[0] \
            * pt["alpha"]
        assert lhs == pytest.approx(
            d["gamma"] + p.g * np.cos(pt["gamma"]) / pt["V"], rel=1e-12)
        assert y["gamma_dot"] == d["gamma"]
        tq1 = np.array([theta[n] for n in R.THETA_Q1])
        lhs = tq1 @ pitch.phi1(s) + theta["q_CM_de"] * pitch.phi2(s)[0] \
            * pt["delta_e"]
        assert lhs == pytest.approx(d["Q"], rel=1e-12, abs=1e-15)
        assert d["alpha"] == pytest.approx(pt["Q"] - d["gamma"], rel=1e-14)


def test_regressor_sizes_match_the_paper():
    assert (len(R.THETA_V1), len(R.THETA_V2)) == (9, 4)
    assert len(R.THETA_G1) + len(R.THETA_G2) == 11
    assert len(R.THETA_Q1) + len(R.THETA_Q2) == 12


def test_rigid_model_is_eq36_by_hand(rng):
    """(36a–e) with the force formulas of ahv-data.md written out."""
    p = AHVParameters()
    for _ in range(10):
        pt = _random_point(rng)
        V, h, g_, a, Q, phi, de = (pt[n] for n in (
            "V", "h", "gamma", "alpha", "Q", "phi", "delta_e"))
        rho = 6.7429e-5 * np.exp(-(h - 85000.0) / 21358.8)
        qb = 0.5 * rho * V ** 2
        L = qb * 17 * (4.6773 * a + 0.76224 * de - 0.018714)
        D = qb * 17 * (5.8224 * a ** 2 - 0.045315 * a + 0.81993 * de ** 2
                       + 2.7699e-4 * de + 0.010131)
        CT = [p.coefficient(n) for n in ("CT_phi_a3", "CT_phi_a2",
                                         "CT_phi_a1", "CT_phi", "CT_3",
                                         "CT_2", "CT_1", "CT_0")]
        T = qb * 17 * ((CT[0] * a ** 3 + CT[1] * a ** 2 + CT[2] * a + CT[3])
                       * phi + CT[4] * a ** 3 + CT[5] * a ** 2 + CT[6] * a
                       + CT[7])
        M = 8.36 * T + qb * 17 * 17 * (6.2926 * a ** 2 + 2.1335 * a + 0.18979
                                       - 1.2897 * de)
        expect = {"V": (T * np.cos(a) - D) / 300 - 32.17 * np.sin(g_),
                  "h": V * np.sin(g_),
                  "gamma": (L + T * np.sin(a)) / (300 * V)
                  - 32.17 * np.cos(g_) / V}
        expect["alpha"] = Q - expect["gamma"]
        expect["Q"] = M / 5e5
        d, _ = _rates(p, pt)
        for n in RIGID_STATES:
            assert d[n] == pytest.approx(expect[n], rel=1e-12, abs=1e-14), n


def test_the_nominal_calibration_is_made_once_and_equals_a_fresh_one():
    # calibrate_flexible() with its defaults (asked for per campaign case)
    # is kept; a call with the same values given explicitly computes anew
    from iictrl.plants.ahv import ETA0, NOMINAL_TRIM_H, NOMINAL_TRIM_V
    first = iictrl.calibrate_flexible()
    assert iictrl.calibrate_flexible() is first
    fresh = iictrl.calibrate_flexible(iictrl.AHVParameters(), NOMINAL_TRIM_V,
                                      NOMINAL_TRIM_H, list(ETA0[0::2]))
    assert fresh is not first
    assert fresh == first
    # other arguments are not answered from the kept one
    other = iictrl.calibrate_flexible(h=NOMINAL_TRIM_H + 1000.0)
    assert other.flexible.n_0 != first.flexible.n_0


def test_truth_model_without_couplings_is_the_rigid_model(rng):
    p = iictrl.calibrate_flexible()
    p0 = dataclasses.replace(p, flexible=p.flexible.without_couplings())
    flex = iictrl.ahv_flexible(p0)
    for _ in range(10):
        pt = _random_point(rng)
        eta = rng.normal(size=6)
        x = [pt[n] for n in RIGID_STATES] + list(eta)
        d_flex = flex.dynamics(0.0, x, [pt["phi"], pt["delta_e"], 0, 0])
        d_rigid, y = _rates(p0, pt)
        np.testing.assert_array_equal(d_flex[:5],
                                      [d_rigid[n] for n in RIGID_STATES])
        y_flex = dict(zip(flex.output_labels, flex.output(
            0.0, x, [pt["phi"], pt["delta_e"], 0, 0])))
        assert y_flex["gamma_dot"] == y["gamma_dot"]


def test_truth_model_modes_and_noise_inputs(rng):
    p = iictrl.calibrate_flexible()
    flex = iictrl.ahv_flexible(p)
    f = p.flexible
    pt = _random_point(rng)
    eta = rng.normal(size=6)
    x = [pt[n] for n in RIGID_STATES] + list(eta)
    u = [pt["phi"], pt["delta_e"], 0.0, 0.0]
    d = dict(zip(flex.state_labels, flex.dynamics(0, x, u)))
    qbar = dict(zip(flex.output_labels, flex.output(0, x, u)))["qbar"]
    for i in range(3):
        N = qbar * (f.n_alpha2[i] * pt["alpha"] ** 2 + f.n_alpha[i]
                    * pt["alpha"] + f.n_0[i] + f.n_de[i] * pt["delta_e"]
                    + sum(f.n_eta[i][j] * eta[2 * j] for j in range(3)))
        e, ed = eta[2 * i], eta[2 * i + 1]
        assert d[f"eta{i + 1}"] == ed
        assert d[f"eta{i + 1}_dot"] == pytest.approx(
            -2 * f.zeta[i] * f.omega[i] * ed - f.omega[i] ** 2 * e + N,
            rel=1e-12)
    d2 = dict(zip(flex.state_labels, flex.dynamics(
        0, x, [pt["phi"], pt["delta_e"], 3.0, -2.0])))
    assert d2["V"] - d["V"] == pytest.approx(3.0, rel=1e-12)
    assert d2["h"] - d["h"] == pytest.approx(-2.0, rel=1e-12)
    assert d2["gamma"] == d["gamma"]


def test_actuators_hold_their_limits():
    act = iictrl.ahv_actuators()
    assert act.output_labels == ["phi", "phi_dot", "delta_e", "delta_e_dot"]
    T = np.linspace(0, 3, 301)
    U = np.vstack([np.where(T < 1.5, 5.0, -5.0), np.where(T < 1, 2.0, -2.0)])
    resp = iictrl.simulate(act, T, U, [0.2, 0, 0.2, 0], hold="zoh")
    lim = iictrl.plants.ahv.ACTUATOR_LIMITS
    for n in ("phi", "delta_e"):
        y = resp.outputs[n]
        assert y.max() <= lim[n]["upper"] + 1e-9
        assert y.min() >= lim[n]["lower"] - 1e-9
        assert np.abs(resp.outputs[n + "_dot"]).max() <= lim[n]["rate"] \
            * (1 + 1e-9)
    with pytest.raises(ValueError, match="unknown actuator"):
        iictrl.ahv_actuators({"canard": {}})


def test_parameters_round_trip_through_json_and_toml(tmp_path):
    p = AHVParameters().with_uncertainty("paper")
    path = tmp_path / "p.json"
    p.save(path)
    q = AHVParameters.load(path)
    assert q == p
    toml = tmp_path / "p.toml"
    toml.write_text('CL_alpha = 5.0\n[flexible]\nomega = [21.0, 50.0, 99.0]\n')
    r = AHVParameters.load(toml)
    assert r.CL_alpha == 5.0 and r.flexible.omega == (21.0, 50.0, 99.0)
    assert r.CD_0 == AHVParameters().CD_0


@pytest.mark.parametrize("content, match", [
    ('{"CL_alfa": 1.0}', "unknown parameter.*CL_alfa"),
    ('{"m": -3}', "m must be > 0"),
    ('{"Iyy": "big"}', "Iyy must be a real number"),
    ('{"flexible": {"omega": [1, 2]}}', "flexible.omega must be 3"),
    ('{"flexible": {"omegas": [1, 2, 3]}}', "unknown flexible parameter"),
    ('{"flexible": {"n_eta": [1, 2, 3]}}', "n_eta must be 3 rows"),
    ('{"scale": {"CX": 1.0}}', "unknown coefficient 'CX'"),
    ('{"m": NaN}', "m must be finite"),
    ('[1, 2]', "expected a table"),
    ('{"m": ', "not valid JSON"),
])
def test_malformed_parameter_files_name_the_field(tmp_path, content, match):
    path = tmp_path / "bad.json"
    path.write_text(content)
    with pytest.raises((ValueError, TypeError), match=match) as info:
        AHVParameters.load(path)
    assert "bad.json" in str(info.value)


def test_parameter_file_extension_is_checked(tmp_path):
    with pytest.raises(ValueError, match=".json or .toml"):
        AHVParameters.load(tmp_path / "p.yaml")
    bad = tmp_path / "bad.toml"
    bad.write_text("m = = 3")
    with pytest.raises(ValueError, match="not valid TOML"):
        AHVParameters.load(bad)
