"""The ±40 % box (issue 14): starts, feasibility, the corner scenario."""

import dataclasses

import numpy as np
import pytest

from iictrl.studies.campaign import (corner_draws, run_campaign, run_chunk,
                                     summarize)
from iictrl.plants.ahv import ACTUATOR_LIMITS, calibrate_flexible
from iictrl.plants.ahv_params import COEFFICIENT_FAMILIES
from iictrl.studies import ahv as study

pytestmark = pytest.mark.filterwarnings(
    "ignore::iictrl.adaptive.TheoremAssumptionWarning")

HORIZON = 61.0


def test_corner_draws_are_the_family_corners_then_each_coefficient():
    draws = corner_draws(0.4)
    names = list(draws[0])
    assert not [n for n in names if n.endswith(("_dc", "_dc2"))]
    assert len(draws) == 16 + 2 * len(names)
    seen = set()
    for d in draws[:16]:
        signs = []
        for fam in "LDMT":
            vals = {d[n] for n in COEFFICIENT_FAMILIES[fam] if n in d}
            assert len(vals) == 1 and abs(vals.pop()) == 0.4
            signs.append(np.sign(d[COEFFICIENT_FAMILIES[fam][0]]))
        seen.add(tuple(signs))
    assert len(seen) == 16                    # every corner, once
    for k, n in enumerate(names):
        for j, sg in enumerate((-0.4, 0.4)):
            d = draws[16 + 2 * k + j]
            assert d[n] == sg and not [m for m in names if m != n and d[m]]


def test_feasibility_is_decided_by_trim_within_the_actuator_limits():
    s = study.AHVSettings()
    base = calibrate_flexible()
    nominal = study.ahv_feasibility(base, s)
    assert nominal["feasible"] and nominal["reason"] == ""
    for key in ("start", "end"):
        t = nominal[key]
        assert ACTUATOR_LIMITS["phi"]["lower"] <= t["phi"] <= \
            ACTUATOR_LIMITS["phi"]["upper"]
        assert abs(t["delta_e"]) <= np.deg2rad(30.0)
    # the end of the manoeuvre is faster and higher: more throttle
    assert nominal["end"]["phi"] > nominal["start"]["phi"]
    # the start trim it returns is the one ahv_start_values would make
    # (a campaign passes it on instead of trimming again)
    start = nominal["trims"]["start"]
    assert start.inputs["phi"] == nominal["start"]["phi"]
    assert study.ahv_start_values(s, base, trim_result=start)[0] == \
        study.ahv_start_values(s, base)[0]
    # case 0 of seed 0 trims at δe = 26.3 deg, inside ±30, but needs φ = 1.85
    from iictrl.studies.campaign import draw_uncertainty
    weak = study.ahv_feasibility(base.with_uncertainty(draw_uncertainty(0, 0)),
                                 s)
    assert abs(weak["start"]["delta_e"]) < np.deg2rad(30.0)
    assert not weak["feasible"]
    assert weak["start"]["phi"] > 1.2
    assert "phi =" in weak["reason"] and \
        "outside the actuator's range [0.05, 1.2]" in weak["reason"]


def test_feasibility_is_decided_against_the_designs_authority():
    """One authority: a trim beyond the protections' elevator caps is
    infeasible for the design that has them (the actuator's ±30° for a
    design without), and so is a vehicle whose engine cannot reach the
    commanded speed on the commanded climb before the acceptance window
    (the speed bound checked by hand on a constant acceleration)."""
    from iictrl.studies.campaign import vertex_draws
    base = calibrate_flexible()
    s = study.AHVSettings()
    lo, hi = study.elevator_authority(s)
    assert np.rad2deg([lo, hi]) == pytest.approx([-25.0, 28.0])
    bare = dataclasses.replace(s, alpha_protection=None,
                               throttle_protection=None)
    assert study.elevator_authority(bare) == (
        ACTUATOR_LIMITS["delta_e"]["lower"],
        ACTUATOR_LIMITS["delta_e"]["upper"])
    draws = vertex_draws()
    # vertices 162 and 163 trim at 28.6 deg (start) and 28.9 deg (end),
    # 163 at less throttle (phi 0.67 against 1.11)
    for k in (162, 163):
        strong = base.with_uncertainty(draws[k])
        f = study.ahv_feasibility(strong, s)
        assert np.rad2deg(f["start"]["delta_e"]) > 28.0
        assert not f["feasible"]
        assert "elevator authority" in f["reason"] and "28]" in f["reason"]
    assert study.ahv_feasibility(strong, bare)["feasible"]
    # within ±30 deg, 162's engine is the limit: at full throttle the
    # elevator must trim the thrust's nose-up moment too, and its drag
    # leaves too little acceleration for the commanded climb
    f = study.ahv_feasibility(base.with_uncertainty(draws[162]), bare)
    assert not f["feasible"] and "full throttle reaches at most" in \
        f["reason"]
    # vertex 6 (every family adverse) trims at phi 1.15 and 1.18: full
    # throttle adds 0.75 and 0.26 ft/s^2 only; at the commanded altitude
    # less still, so the fastest speed on the commanded climb stays far
    # short of V_ref at the acceptance window
    slow = study.ahv_feasibility(base.with_uncertainty(draws[6]), s)
    a0, a1 = slow["start"]["acceleration"], slow["end"]["acceleration"]
    assert 0.0 < a1 < a0 < 1.0
    assert slow["authority"]["speed_short"] > study.ACCEPTANCE_BOUNDS["V"]
    assert not slow["feasible"] and "full throttle reaches at most" in \
        slow["reason"]
    # the bound by hand for a constant acceleration a and no climb: V
    # follows V_ref while V_ref's rate dV w^2 t e^(-w t) is below a, then
    # gains a per second from the t* where the two are equal
    from scipy.optimize import brentq
    t_w = s.horizon - study.ACCEPTANCE_WINDOW
    w = s.V_omega
    level = dataclasses.replace(s, dh=1e-9)

    def v_ref(t):
        return s.V0 + s.dV * (1 - (1 + w * t) * np.exp(-w * t))

    for a in (0.3, 50.0):
        V, V_ref = study._speed_bound(level, lambda V, h: a, 32.17,
                                      dt=0.001)
        assert V_ref == pytest.approx(v_ref(t_w), rel=1e-12)
        if a > s.dV * w / np.e:          # above the reference's peak rate
            want = v_ref(t_w)
        else:
            t_star = brentq(lambda t: s.dV * w * w * t * np.exp(-w * t)
                            - a, 0.0, 1.0 / w)
            want = v_ref(t_star) + a * (t_w - t_star)
        assert V == pytest.approx(want, abs=1e-3)
    # the nominal vehicle: full throttle, pitch-trimmed, adds over
    # 19 ft/s^2 (19.26)
    nominal = study.ahv_feasibility(base, s)
    assert nominal["start"]["acceleration"] > 19.0
    assert nominal["authority"]["speed_short"] == 0.0


def test_truth_trim_start_is_an_equilibrium_of_the_vehicle():
    """Plant, filters and actuators at the vehicle's own trim: with the
    references held at (V0, h0), the plant's states do not move at t = 0
    (the estimates start at nominal, as the controller does not know ΔC).
    From the nominal trim the same vehicle is not in equilibrium."""
    s = study.AHVSettings()
    loop = study.ahv_closed_loop("sigma", s)
    u = np.array([s.V0, s.h0, 0.0, 0.0])
    plant = [i for i, lab in enumerate(loop.state_labels)
             if lab.startswith("ahv_")]
    x_truth, res = study.ahv_initial_state(loop, s, start="truth-trim")
    x_nom, _ = study.ahv_initial_state(loop, s, start="nominal-trim")
    scale = np.maximum(np.abs(x_truth[plant]), 1.0)
    moving = np.abs(loop.dynamics(0.0, x_nom, u)[plant]) / scale
    still = np.abs(loop.dynamics(0.0, x_truth, u)[plant]) / scale
    assert still.max() < 1e-8 and moving.max() > 1e-4
    truth = next(b for b in loop.syslist if b.name == "ahv").params["ahv"]
    assert x_truth[loop.state_labels.index("actuators_delta_e")] == \
        res.inputs["delta_e"]
    # the estimates start at the nominal θ either way
    est = [i for i, lab in enumerate(loop.state_labels) if "thetahat" in lab]
    np.testing.assert_array_equal(x_truth[est], x_nom[est])
    assert truth.scale                          # the loop flies the hard case
    with pytest.raises(ValueError, match="start must be one of"):
        study.ahv_initial_state(loop, s, start="cruise")


@pytest.mark.slow
def test_a_shortened_corner_run(tmp_path):
    """Three corner cases through the campaign code (the full scenario is
    the README's command): every row says feasible or why not, the store
    records the start, and the summary counts over feasible cases."""
    rows = run_chunk("ahv-corners", 0, [15, 16, 3], horizon=HORIZON)
    assert [r["case"] for r in rows] == [3, 15, 16]
    for r in rows:
        assert r["draw"] == corner_draws()[r["case"]]
        assert r["metrics"]["feasible"] in (0.0, 1.0)
        if r["status"] == "infeasible":
            assert r["reason"]
    with pytest.raises(ValueError, match="ahv-corners has 56 cases"):
        run_campaign(str(tmp_path / "c.sqlite"), "ahv-corners", n=3)


def test_summary_rates_are_over_feasible_cases(tmp_path):
    from iictrl.studies.campaign import METRICS, case_draw
    from iictrl.studies.store import CampaignStore
    meta = {"scenario": "ahv-fig5", "n": 4, "seed": 0, "spread": 0.4,
            "horizon": HORIZON, "dt": 0.01, "start": "truth-trim"}
    path = tmp_path / "s.sqlite"
    ok = dict.fromkeys(METRICS, 0.5)
    with CampaignStore(str(path), meta) as st:
        st.write([
            dict(case=0, draw=case_draw("ahv-fig5", 0, 0),
                 status="infeasible", reason="phi",
                 metrics={"feasible": 0.0}, elapsed=0.0),
            dict(case=1, draw=case_draw("ahv-fig5", 0, 1),
                 status="ok", reason="",
                 metrics={**ok, "tracks": 1.0}, elapsed=1.0),
            dict(case=2, draw=case_draw("ahv-fig5", 0, 2),
                 status="ok", reason="",
                 metrics={**ok, "tracks": 0.0, "delta_e_late_pp_deg": 3.0},
                 elapsed=1.0),
            dict(case=3, draw=case_draw("ahv-fig5", 0, 3),
                 status="diverged", reason="lost",
                 metrics={"t_fail": 2.0, "feasible": 1.0}, elapsed=1.0)])
    out = summarize(str(path))
    assert out["infeasible"] == 1 and out["feasible"] == 3
    assert out["success_rate"] == pytest.approx(2 / 3)
    assert out["tracking_rate"] == pytest.approx(1 / 3)
    assert out["steady_rate"] == pytest.approx(1 / 3)
    assert out["meta"]["start"] == "truth-trim"


def test_truth_start_of_a_fault_loop_puts_the_delay_at_rest():
    """The input-delay loop (a Padé block on δe_c): from the vehicle's own
    trim the delay states satisfy A x + B δe_c = 0 for the new δe_c."""
    from iictrl.studies.campaign import _start_state
    from iictrl.studies.faults import fault_loop
    s = study.AHVSettings()
    sys_, x0 = fault_loop("input-delay")
    p = calibrate_flexible().with_uncertainty("paper")
    vals, res = study.ahv_start_values(s, p)
    x = _start_state(sys_, vals)
    delay = next(b for b in sys_.syslist if b.name == "delay")
    so = sys_.state_offset[sys_.syslist.index(delay)]
    xd = x[so:so + delay.nstates]
    de = res.inputs["delta_e"]
    np.testing.assert_allclose(np.asarray(delay.A) @ xd
                               + np.asarray(delay.B)[:, 0] * de, 0.0,
                               atol=1e-9 * max(1.0, abs(de)))
    assert x[sys_.state_labels.index("actuators_delta_e")] == de


def test_rk4_step_too_long_for_a_fast_linear_block_is_refused(tmp_path):
    from iictrl.backends.compiled import simulate_batch
    from iictrl.studies.faults import fault_loop
    sys_, x0 = fault_loop("input-delay")
    T = np.linspace(0.0, 0.1, 3)
    with pytest.raises(ValueError, match=r"block 'delay' has a pole of "
                                         r"magnitude 1017 1/s, which needs "
                                         r"dt <= 0\.00246 s"):
        simulate_batch(sys_, T, {"V_r": 7946.4, "h_r": 86000.0}, x0,
                       dt=0.01)
    with pytest.raises(ValueError, match="too long for the fixed-step RK4"):
        run_campaign(str(tmp_path / "d.sqlite"), "ahv-input-delay", n=2,
                     horizon=HORIZON)
    assert not (tmp_path / "d.sqlite").exists()


def test_pitch_recovery_bound_full_throttle_takes_away_the_authority():
    """Case 322 of seed 0 (ΔC_M^δe = −0.39, ΔC_M^0 = +0.37), from the
    nominal trim: full nose-down elevator at once arrests its pitch-up
    with the throttle held at trim, but not with the throttle at its
    upper limit (the thrust's nose-up moment): no controller could then
    keep it, which is what the throttle protection prevents."""
    from iictrl.studies.campaign import case_draw
    p = calibrate_flexible().with_uncertainty(case_draw("ahv-fig5", 0, 322))
    held = study.ahv_pitch_recovery(p, horizon=2.0)
    assert held["arrested"] and 0.0 < held["t_arrest"] < 2.0
    assert held["alpha_peak"] < np.deg2rad(10.0)
    full = study.ahv_pitch_recovery(p, phi=1.2, horizon=2.0)
    assert not full["arrested"] and full["t_arrest"] is None
    assert full["alpha_peak"] > np.deg2rad(10.0)
    with pytest.raises(ValueError, match="reaction"):
        study.ahv_pitch_recovery(p, reaction=-0.1)
    with pytest.raises(ValueError, match="horizon must exceed reaction"):
        study.ahv_pitch_recovery(p, reaction=2.0, horizon=1.0)
    with pytest.raises(ValueError, match=r"phi must be within .*1\.2"):
        study.ahv_pitch_recovery(p, phi=1.5)


def test_the_vertex_scenario_crosses_moment_signs_with_family_levels(
        tmp_path):
    """ahv-vertices (issue 35): each pitching-moment coefficient at ±0.4
    on its own, crossed with the lift, drag and thrust families at −0.4,
    0, +0.4: 432 fixed cases, among them the pure moment vertex (a weak
    elevator with a destabilizing moment, everything else nominal) that
    ahv-corners never flies."""
    import itertools
    from iictrl.plants.ahv_params import COEFFICIENT_FAMILIES
    from iictrl.studies.campaign import (FIXED_CASES, case_draw,
                                         vertex_draws)
    draws = vertex_draws()
    assert len(draws) == 432 and FIXED_CASES["ahv-vertices"] is vertex_draws
    moment = ("CM_alpha2", "CM_alpha", "CM_0", "CM_de")
    fams = {f: [n for n in COEFFICIENT_FAMILIES[f] if n in draws[0]]
            for f in "LDT"}
    seen = set()
    for d in draws:
        key = tuple(d[n] for n in moment)
        assert set(key) <= {-0.4, 0.4}
        levels = []
        for f, names in fams.items():
            vals = {d[n] for n in names}
            assert len(vals) == 1 and vals <= {-0.4, 0.0, 0.4}
            levels.append(vals.pop())
        seen.add(key + tuple(levels))
    assert seen == set(itertools.product(
        (-0.4, 0.4), (-0.4, 0.4), (-0.4, 0.4), (-0.4, 0.4),
        (-0.4, 0.0, 0.4), (-0.4, 0.0, 0.4), (-0.4, 0.0, 0.4)))
    pure = {"CM_de": -0.4, "CM_alpha": 0.4, "CM_0": 0.4}
    assert any(all(d[n] == v for n, v in pure.items())
               and all(d[n] == 0.0 for f in "LDT" for n in fams[f])
               for d in draws)
    assert case_draw("ahv-vertices", 123, 7) == draws[7]   # seed unused
    with pytest.raises(ValueError, match="ahv-vertices has 432 cases"):
        run_campaign(str(tmp_path / "v.sqlite"), "ahv-vertices", n=3)


def test_unrecoverable_from_the_nominal_trim():
    """A vehicle whose pitch-up full nose-down elevator and minimum
    throttle at t = 0 cannot arrest (the bound on any controller) is
    infeasible from the nominal trim: ahv_unrecoverable says why, and a
    campaign that loses it from that start counts it infeasible with the
    loss kept in the reason. From its own trim the same vehicle is flown."""
    from iictrl.studies.campaign import vertex_draws
    base = calibrate_flexible()
    s = study.AHVSettings()
    assert study.ahv_unrecoverable(base.with_uncertainty({}), s) is None
    moment = base.with_uncertainty(vertex_draws()[175])   # C_M adverse
    why = study.ahv_unrecoverable(moment, s)
    assert why is not None and "no controller" in why
    best = study.ahv_pitch_recovery(moment, s, reaction=0.0,
                                    phi=ACTUATOR_LIMITS["phi"]["lower"])
    assert not best["arrested"] and best["alpha_peak"] > np.deg2rad(10.0)
    (row,) = run_chunk("ahv-vertices", 0, [175], horizon=10.0,
                       start="nominal-trim")
    assert row["status"] == "infeasible", row["reason"]
    assert "no controller" in row["reason"] and "the loop lost it" in \
        row["reason"]
    assert row["metrics"]["feasible"] == 0.0
    (own,) = run_chunk("ahv-vertices", 0, [175], horizon=10.0,
                       start="truth-trim")
    assert own["status"] == "ok", own["reason"]


def test_throttle_protection_reads_the_desired_deflection():
    s = study.AHVSettings()
    names = {b.name: b for b in study.ahv_closed_loop("sigma", s).syslist}
    assert names["throttle_protection"].input_labels == [
        "phi_cd", "phi", "delta_e_cd"]
    old = dataclasses.replace(s, throttle_reads="delta_e")
    names = {b.name: b for b in study.ahv_closed_loop("sigma", old).syslist}
    assert names["throttle_protection"].input_labels == [
        "phi_cd", "phi", "delta_e"]
    with pytest.raises(ValueError, match="settings.throttle_reads"):
        study.ahv_closed_loop("sigma", dataclasses.replace(
            s, throttle_reads="delta_e_c"))


def test_the_recovery_bound_does_not_depend_on_the_design():
    """ahv_pitch_recovery flies the physical actuators from the trim
    deflections whatever the design models them as: the paper's design
    (command filters as the actuators, no actuator states of its own)
    gets the same bound as the default."""
    from iictrl.studies.campaign import vertex_draws
    p = calibrate_flexible().with_uncertainty(vertex_draws()[293])
    lower = ACTUATOR_LIMITS["phi"]["lower"]
    a = study.ahv_pitch_recovery(p, study.AHVSettings(), phi=lower)
    b = study.ahv_pitch_recovery(p, study.AHVSettings.paper(), phi=lower)
    assert a == b and a["arrested"]


def test_engine_bound_lowers_the_throttle_to_what_the_elevator_trims():
    """When full throttle needs more elevator than the authority leaves,
    the engine bound takes the largest throttle whose pitch trim fits:
    there the elevator sits at the limit, and the acceleration is that
    trim's V̇, less than full throttle's."""
    from iictrl.plants.ahv import ahv_flexible
    from iictrl.plants.ahv_trim import trim, trim_at_throttle
    base = calibrate_flexible()
    body = ahv_flexible(base)
    level = trim(body, 7846.4, 85000.0, params=base)
    full = trim_at_throttle(body, 7846.4, 85000.0, 1.2, params=base)
    de0, de1 = level.inputs["delta_e"], full.inputs["delta_e"]
    assert de0 < de1
    cap = 0.5 * (de0 + de1)
    got = study._full_throttle_acceleration(body, base, level,
                                            (-0.5, cap))
    # the throttle whose trim puts the elevator at the cap, by hand
    from scipy.optimize import brentq
    phi_cap = brentq(lambda p: trim_at_throttle(
        body, 7846.4, 85000.0, p, params=base).inputs["delta_e"] - cap,
        level.inputs["phi"], 1.2, xtol=1e-10)
    want = trim_at_throttle(body, 7846.4, 85000.0, phi_cap,
                            params=base).acceleration
    assert 0.0 < got < full.acceleration
    # bisection to 1e-4 in φ, V̇ about linear in φ between the trims
    slope = full.acceleration / (1.2 - level.inputs["phi"])
    assert got == pytest.approx(want, abs=2.0 * slope * 1e-4)
    assert got <= want
    # the full-throttle value when the authority has room for it
    assert study._full_throttle_acceleration(
        body, base, level, (-0.5, 0.5)) == full.acceleration
    # a level trim outside the authority: no usable throttle
    assert study._full_throttle_acceleration(
        body, base, level, (-0.5, 0.5 * de0)) is None
