"""The paper's AHV design as written (design='paper', issue 35): its
structure, its block-uniform adaptation against (40), (48), (59) written
out by hand, the named designs and their deprecations."""

import json
import warnings

import numpy as np
import pytest

from iictrl.plants import ahv_regressors as R
from iictrl.plants.ahv import ACTUATOR_LIMITS, ahv_rigid
from iictrl.plants.ahv_trim import trim
from iictrl.studies import ahv as study


def _gains(settings, law="sigma"):
    nominal, _ = study._truth_parameters(settings)
    res = trim(ahv_rigid(nominal), settings.V0, settings.h0)
    point = {**res.states, **res.inputs, "qbar": nominal.qbar_ref}
    return nominal, point, study._loop_gains(settings, law, nominal, point)


def test_block_adaptation_is_one_r_per_block_and_one_sigma_per_loop():
    """r_b = κ‖θ_b‖/(‖Φ_b‖ k e_ref) over θ_i1 and θ_i2, σ = 1/(τ max r_b),
    by hand from the nominal θ and the regressors at the nominal trim."""
    s = study.AHVSettings.paper()
    nominal, point, (vel, alt) = _gains(s)
    theta = R.true_theta(nominal)
    scale = study._regressor_scales(nominal, point)
    steps = {"V": (vel[0], (R.THETA_V1, R.THETA_V2), s.k_V),
             "gamma": (alt[0], (R.THETA_G1, R.THETA_G2), s.k_gamma),
             "Q": (alt[2], (R.THETA_Q1, R.THETA_Q2), s.k_Q)}
    for loop, (g, blocks, k) in steps.items():
        rb = []
        for names in blocks:
            th = np.sqrt(sum(theta[n] ** 2 for n in names))
            ph = np.sqrt(sum(scale[n] ** 2 for n in names))
            rb.append(s.kappa[loop] * th / (ph * k * s.e_ref[loop]))
        want = np.concatenate([np.full(len(b), r) for b, r in
                               zip(blocks, rb)])
        np.testing.assert_allclose(np.diag(g.r) if np.ndim(g.r) == 2
                                   else g.r, want, rtol=1e-12)
        sigma = np.broadcast_to(g.sigma, want.shape)
        np.testing.assert_allclose(sigma, 1.0 / (s.tau[loop] * max(rb)),
                                   rtol=1e-12)
        # the σ-centre and θ̂(0) are the nominal θ
        names = [n for b in blocks for n in b]
        np.testing.assert_array_equal(
            np.asarray(g.theta_c, float), [theta[n] for n in names])
    # σ-centre 0, the paper's σ(θ̂ + β)
    _, _, (vel0, _) = _gains(study.AHVSettings.paper(sigma_centre="zero"))
    assert not np.any(np.asarray(vel0[0].theta_c, float))
    # the pure law: σ = 0, the same r
    _, _, (velp, _) = _gains(s, law="pure")
    assert not np.any(velp[0].sigma)
    np.testing.assert_array_equal(velp[0].r, vel[0].r)


def test_paper_design_structure():
    """No speed or converter integral, no protections, no low-pass (φ_γ1
    reads the measured δe), and the φ and δe command filters are the
    actuator model, the actuators block a pass-through without states."""
    s = study.AHVSettings.paper()
    loop = study.ahv_closed_loop("sigma", s)
    names = {b.name: b for b in loop.syslist}
    for absent in ("speed_integral", "alpha_protection",
                   "throttle_protection", "elevator_lowpass"):
        assert absent not in names
    assert "delta_e_lp" not in names["hctrl"].input_labels
    assert names["actuators"].nstates == 0
    assert names["phi_filter"].input_labels == ["phi_cd"]
    assert names["alpha_filter"].input_labels == ["alpha_cd"]
    assert s.k_Vi == 0.0 and s.k_hi == 0.0
    for key in ("phi", "delta_e"):
        a = ACTUATOR_LIMITS[key]
        assert s.filters[key] == (a["omega_n"], a["lower"], a["upper"],
                                  a["rate"], a["zeta"])
    # its one authority is the actuator's
    assert study.elevator_authority(s) == (ACTUATOR_LIMITS["delta_e"][
        "lower"], ACTUATOR_LIMITS["delta_e"]["upper"])
    # the pass-through: δe = δe_c, φ = φ_c (and their rates)
    act = names["actuators"]
    assert act.input_labels == ["phi_c", "phi_c_dot", "delta_e_c",
                                "delta_e_c_dot"]
    assert act.output_labels == ["phi", "phi_dot", "delta_e", "delta_e_dot"]
    np.testing.assert_array_equal(act.D, np.eye(4))
    x0, res = study.ahv_initial_state(loop, s, start="truth-trim")
    y = loop.output(0.0, x0, np.array([s.V0, s.h0, 0.0, 0.0]))
    # from its own trim the vehicle is in equilibrium (the filters at
    # rest on the trim deflection feed the plant directly)
    dx = loop.dynamics(0.0, x0, np.array([s.V0, s.h0, 0.0, 0.0]))
    plant = [i for i, lab in enumerate(loop.state_labels)
             if lab.startswith("ahv_")]
    scale = np.maximum(np.abs(x0[plant]), 1.0)
    assert np.abs(dx[plant] / scale).max() < 1e-8
    assert np.all(np.isfinite(y))


def test_structure_options_are_checked():
    with pytest.raises(ValueError, match="settings.adaptation must be one"):
        study.ahv_closed_loop("sigma", study.AHVSettings(adaptation="diag"))
    with pytest.raises(ValueError, match="settings.actuators must be one"):
        study.ahv_closed_loop("sigma", study.AHVSettings(actuators="ideal"))
    with pytest.raises(ValueError, match="kappa_entries must be empty"):
        study.ahv_closed_loop("sigma", study.AHVSettings(adaptation="block"))


def test_named_designs_and_history_deprecation():
    assert study.DESIGNS == ("default", "paper")
    assert study.design_settings("paper") == study.AHVSettings.paper()
    for name in study.HISTORY_DESIGNS:
        with pytest.warns(FutureWarning, match="kept as history"):
            study.design_settings(name)
    assert study.design_settings.__doc__
    with pytest.raises(ValueError, match="design must be one of"):
        study.design_settings("papr")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        study.design_settings("default")


def test_cli_design_option(capsys):
    from iictrl.cli import build_parser
    p = build_parser()
    assert p.parse_args(["margins", "--design", "paper"]).design == "paper"
    assert p.parse_args(["margins", "--design", "slow-gamma"]).design == \
        "slow-gamma"
    assert "kept as history" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        p.parse_args(["worstcase", "--design", "nope"])
    assert "invalid choice: 'nope'" in capsys.readouterr().err


def test_reproduce_names_the_design(tmp_path):
    """``reproduce --design paper`` writes fig5_paper.* and the JSON names
    it (the paper's infinite low-pass bandwidth as the string 'inf')."""
    from iictrl.cli import main
    assert main(["-q", "reproduce", "fig5", "--design", "paper", "--out",
                 str(tmp_path), "--horizon", "1", "--backend",
                 "numpy"]) == 0
    for suffix in (".png", "_sigma.csv", "_pure.csv", "_metrics.json"):
        assert (tmp_path / f"fig5_paper{suffix}").is_file()
    assert not (tmp_path / "fig5.png").exists()
    text = (tmp_path / "fig5_paper_metrics.json").read_text()
    rep = json.loads(text)
    assert rep["design"] == "paper"
    assert rep["settings"]["delta_e_lowpass"] == "inf"
    assert rep["settings"]["adaptation"] == "block"


@pytest.mark.slow
def test_paper_design_flies_the_hard_case():
    """The paper's structure with the default's gains flies Fig. 5 within
    the acceptance bounds and reaches the command (measured: 0.017 ft/s,
    0.21 ft over the last 30 s; -0.82 ft at the end)."""
    s = study.AHVSettings.paper()
    m = study.ahv_metrics(study.run_ahv("fig5", "sigma", settings=s,
                                        backend="numba"), s)
    assert m["V_error"]["max_last"] <= 0.5
    assert m["h_error"]["max_last"] <= 1.0
    assert abs(m["h_error"]["end_vs_command"]) <= 1.0
    assert abs(m["V_error"]["end_vs_command"]) <= 0.5


def test_reproduce_with_settings_of_your_own_keeps_the_plain_names(tmp_path):
    from iictrl.studies.reproduce import reproduce_ahv
    rep = reproduce_ahv("fig5", str(tmp_path),
                        settings=study.AHVSettings(k_Q=7.5), horizon=1.0,
                        hold_check=False, backend="numpy")
    assert rep["design"] == "custom" and rep["settings"]["k_Q"] == 7.5
    assert (tmp_path / "fig5.png").is_file()
    assert (tmp_path / "fig5_metrics.json").is_file()
