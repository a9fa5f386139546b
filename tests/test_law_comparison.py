"""The registry's adaptive laws on any strict-feedback design (issue 34):
law_gains against the laws written out by hand, the MDS study's own
registry, and compare_laws on the tests' own arm (tests/arm_loop.py)."""

import warnings

import numpy as np
import pytest

import iictrl
from iictrl import (DeadZone, EModification, StepGains,
                    TheoremAssumptionWarning)
from iictrl.law_comparison import LAWS, compare_laws, law_gains
from iictrl.studies import laws as study_laws
from iictrl.studies.mds import MDSSettings

import arm_loop


def _arm_design():
    """The design as a user gets it back from a loop of their own."""
    loop = arm_loop.loop()
    law = iictrl.controller_law(next(b for b in loop.syslist
                                     if b.name == "ctrl"))
    assert list(law.gains) == arm_loop.design()
    return law.model, list(law.gains)


def _resolved(g, names):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", TheoremAssumptionWarning)
        return g.resolve(names, "test")


def test_the_registry_is_the_studies_one():
    assert study_laws.LAWS is LAWS
    assert tuple(study_laws._laws()) == LAWS


def test_each_law_against_its_definition():
    model, gains = _arm_design()
    e_ref = [0.01, 0.02, 0.05]           # rad, rad/s, A
    names = model.steps[1].estimated
    assert names == ("a1", "a2", "b1")
    r, sigma, theta_c, theta0 = _resolved(gains[1], names)
    for law in LAWS:
        new = law_gains(law, model, gains, e_ref=e_ref)
        # the first step estimates nothing: never changed
        assert new[0] is gains[0]
        g = new[1]
        r2, sigma2, theta_c2, theta02 = _resolved(g, names)
        np.testing.assert_array_equal(r2, r)
        np.testing.assert_array_equal(theta_c2, theta_c)
        np.testing.assert_array_equal(theta02, theta0)
        assert g.k == gains[1].k
        want_sigma = {"ii-pure": 0 * sigma, "lyap-pure": 0 * sigma,
                      "ii-emod": sigma / 0.02}.get(law, sigma)
        np.testing.assert_allclose(sigma2, want_sigma, rtol=1e-15)
        assert g.estimator == ("lyapunov" if law.startswith("lyap")
                               else "ii")
        mod = g.modification
        if law == "ii-switching":
            np.testing.assert_allclose(mod.M0, 0.4 * np.abs(theta_c))
        elif law == "ii-emod":
            assert mod == EModification()
        elif law == "ii-deadzone":
            assert mod == DeadZone(0.1 * 0.02) and type(mod.e0) is float
        elif law == "ii-projection":
            np.testing.assert_allclose(mod.lower, theta_c - 0.6 * np.abs(
                theta_c))
            np.testing.assert_allclose(mod.upper, theta_c + 0.6 * np.abs(
                theta_c))
        else:
            assert mod is None
    assert law_gains("ii-sigma", model, gains) == gains


def test_the_mds_study_is_the_generic_law_with_its_own_sizes():
    """The MDS registry's pure, e-mod, dead-zone and Lyapunov laws are
    law_gains with e_ref = 0.05 m/s for its adaptive step (its σ_e =
    σ/0.05, e0 = 0.005 m/s)."""
    s = MDSSettings()
    model = iictrl.mds_strict_feedback_model()
    base = [StepGains(k=s.k1),
            StepGains(k=s.k2, r=s.r, sigma=s.sigma, theta_c=s.theta_c,
                      theta_hat0=s.theta_hat0, g_min=s.g_min)]
    names = model.steps[1].estimated
    registry = study_laws._laws()
    for law in ("ii-pure", "ii-emod", "ii-deadzone", "lyap-sigma",
                "lyap-pure"):
        ours = law_gains(law, model, base, e_ref=0.05)[1]
        kind, mod, est, scale = registry[law]
        sigma = np.asarray(s.sigma, float) * scale if kind == "sigma" \
            else np.zeros(len(names))
        assert ours.estimator == est
        if isinstance(mod, DeadZone):      # 0.1 · 0.05 against 0.005
            assert ours.modification.e0 == pytest.approx(mod.e0, rel=1e-15)
        else:
            assert ours.modification == mod
        np.testing.assert_allclose(_resolved(ours, names)[1], sigma,
                                   rtol=1e-15)


def test_bad_law_options_are_named():
    model, gains = _arm_design()
    with pytest.raises(ValueError, match="law must be one of"):
        law_gains("ii-magic", model, gains)
    with pytest.raises(ValueError, match=r"e_ref must be one finite value "
                                         r"> 0 or one per step \(3\)"):
        law_gains("ii-emod", model, gains, e_ref=[1.0, 2.0])
    with pytest.raises(ValueError, match=r"box must be a number in \(0, 1\)"):
        law_gains("ii-projection", model, gains, box=1.5)
    zero = [gains[0], StepGains(k=6.0, r=1.0, sigma=0.05,
                                theta_c=[0.0, 0.4, 1.5]), gains[2]]
    with pytest.raises(ValueError, match=r"theta_c = 0 for \['a1'\]"):
        law_gains("ii-switching", model, zero)
    with pytest.raises(ValueError, match="one StepGains per step"):
        law_gains("ii-pure", model, gains[:2])
    with pytest.raises(ValueError, match="given twice"):
        compare_laws(arm_loop.loop_with_gains, model, gains,
                     ["ii-sigma", "ii-sigma"])


def test_compare_laws_runs_the_same_campaign_per_law(tmp_path):
    model, gains = _arm_design()
    common = dict(uncertainty={"arm.b2": (3.5, 6.5)}, inputs={"r": 0.8},
                  horizon=3.0, dt=0.005,
                  metrics=[iictrl.Tracking("q", "x_d", tol=0.02)], n=3,
                  seed=4, workers=1, backend="numpy")
    with pytest.warns(TheoremAssumptionWarning, match="pure laws"):
        out = compare_laws(arm_loop.loop_with_gains, model, gains,
                           ["ii-sigma", "ii-pure", "lyap-sigma"],
                           store_dir=tmp_path, **common)
    assert list(out) == ["ii-sigma", "ii-pure", "lyap-sigma"]
    for law, summary in out.items():
        assert summary["status"] == {"ok": 3}, law
        assert (tmp_path / f"{law}.sqlite").exists()
    # the same draws for every law
    draws = {law: [w["draw"] for w in s["worst"]] for law, s in out.items()}
    key = sorted(map(str, draws["ii-sigma"]))
    assert all(sorted(map(str, d)) == key for d in draws.values())
    # ii-sigma is the design itself: its campaign's numbers
    plain = iictrl.run_campaign(
        str(tmp_path / "plain.sqlite"),
        iictrl.Campaign(arm_loop.loop, common["uncertainty"],
                        inputs=common["inputs"], horizon=3.0, dt=0.005,
                        metrics=common["metrics"]), 3, seed=4, workers=1,
        progress=False, backend="numpy")
    assert plain["percentiles"] == out["ii-sigma"]["percentiles"]
    # and another law moves them
    assert out["ii-pure"]["percentiles"] != out["ii-sigma"]["percentiles"]
