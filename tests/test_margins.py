"""Frozen-parameter loop analysis (issue 5, first part)."""

import warnings

import numpy as np
import pytest
import control as ct

import iictrl
from iictrl.margins import (FREEZINGS, disk_margin, freeze_at, frozen_loop,
                            loop_margins, loop_transfer)
from iictrl.studies.mds import MDSSettings, mds_closed_loop


@pytest.fixture(scope="module")
def mds_point():
    s = MDSSettings()
    sys = mds_closed_loop("sigma", s)
    resp = iictrl.simulate(sys, np.linspace(0, 30, 301), {"r": 1.0})
    return sys, resp.states[:, -1], np.array([1.0, 0.0])


def test_siso_disk_margin_equals_python_control():
    L = ct.ss(ct.tf([4], [1, 2, 1]) * ct.tf([1], [0.1, 1]))
    w = np.logspace(-3, 3, 4000)
    dm, dgm_db, dpm = ct.disk_margins(L, w)
    m = loop_margins(L, w)
    assert m["disk_margin"] == pytest.approx(dm, rel=1e-12)
    assert m["disk_gain_margin_dB"] == pytest.approx(dgm_db, rel=1e-12)
    assert m["disk_phase_margin"] == pytest.approx(dpm, rel=1e-12)
    gm, pm, _, _, wgc, _ = ct.stability_margins(L)
    assert m["gain_margin"] == pytest.approx(gm, rel=1e-9)
    assert m["phase_margin"] == pytest.approx(pm, rel=1e-9)
    assert m["delay_margin"] == pytest.approx(np.deg2rad(pm) / wgc, rel=1e-9)


def test_mimo_disk_margin_of_decoupled_loops_is_the_worst_channel():
    w = np.logspace(-3, 3, 3000)
    L1 = ct.ss(ct.tf([4], [1, 2, 1]))
    L2 = ct.ss(ct.tf([2], [1, 1]) * ct.tf([1], [0.05, 1]))
    L = ct.append(L1, L2)
    assert disk_margin(L, w) == pytest.approx(
        min(disk_margin(L1, w), disk_margin(L2, w)), rel=1e-12)


def _coupled_loop():
    """A 2x2 loop with strong cross-coupling (the spinning satellite of
    python-control's disk-margin example)."""
    P = ct.ss([[0, 10], [-10, 0]], np.eye(2), [[1, 10], [-10, 1]], 0)
    K = ct.ss([], [], [], [[1, -2], [0, 1]])
    return P * K


def test_mimo_disk_margin_of_a_decoupled_loop_written_out():
    # L = diag(L1, L2): M = ½(S − T) is diagonal, μ(M) = max|M_ii| and
    # σ̄(M) too; |M_ii| = |½(1 − L_i)/(1 + L_i)| by hand
    w = np.logspace(-2, 2, 500)
    L = ct.append(ct.ss(ct.tf([4], [1, 2, 1])), ct.ss(ct.tf([2], [1, 1])))
    s = 1j * w
    m1 = np.abs(0.5 * (1 - 4 / (s + 1) ** 2) / (1 + 4 / (s + 1) ** 2))
    m2 = np.abs(0.5 * (1 - 2 / (s + 1)) / (1 + 2 / (s + 1)))
    hand = 1 / np.max(np.maximum(m1, m2))
    assert disk_margin(L, w) == pytest.approx(hand, rel=1e-9)
    assert disk_margin(L, w, "full") == pytest.approx(hand, rel=1e-9)


def test_mimo_disk_margin_is_the_mu_bound_and_independent_of_units():
    w = np.logspace(-1, 3, 1001)
    L = _coupled_loop()
    diag, full = disk_margin(L, w), disk_margin(L, w, "full")
    assert full < diag
    # the optimum over D is a minimum: no scaling on a grid does better
    resp = np.moveaxis(np.asarray(L(1j * w)), 2, 0)
    ok = np.all(np.isfinite(resp), axis=(1, 2))
    resp = resp[ok]
    S = np.linalg.inv(np.eye(2) + resp)
    M = 0.5 * (S - resp @ S)
    best = np.full(len(M), np.inf)
    for d in np.logspace(-3, 3, 601):
        D = np.diag([1.0, d])
        best = np.minimum(best, np.linalg.norm(
            D @ M @ np.linalg.inv(D), 2, axis=(1, 2)))
    assert diag >= 1 / best.max() - 1e-12
    assert diag == pytest.approx(1 / best.max(), rel=1e-3)
    # rescaling a channel (units: rad -> deg on input and output) leaves
    # the multiloop margin unchanged and changes the full-block one
    D = ct.ss([], [], [], np.diag([1.0, 57.3]))
    Di = ct.ss([], [], [], np.diag([1.0, 1 / 57.3]))
    scaled = D * L * Di
    assert disk_margin(scaled, w) == pytest.approx(diag, rel=1e-9)
    assert abs(disk_margin(scaled, w, "full") - full) > 1e-3
    with pytest.raises(ValueError, match="structure must be"):
        disk_margin(L, w, "block")


def test_mimo_disk_margin_equals_python_control_with_slycot():
    pytest.importorskip("slycot")
    w = np.logspace(-1, 3, 1001)
    L = _coupled_loop()
    with warnings.catch_warnings():
        # the grid hits the satellite's pole at 10 rad/s
        warnings.simplefilter("ignore", RuntimeWarning)
        dm = ct.disk_margins(L, w)[0]
        ours = disk_margin(L, w)
    assert ours == pytest.approx(dm, rel=1e-9)
    # three loops: the bound is still exact (three scalar blocks)
    rng = np.random.default_rng(3)
    A = rng.normal(size=(6, 6))
    A -= (np.max(np.linalg.eigvals(A).real) + 0.5) * np.eye(6)
    L3 = ct.ss(A, rng.normal(size=(6, 3)), 3 * rng.normal(size=(3, 6)), 0)
    assert disk_margin(L3, w) == pytest.approx(ct.disk_margins(L3, w)[0],
                                               rel=1e-7)


def test_freezings_hold_the_right_things(mds_point, rng):
    sys, x_op, u_op = mds_point
    ctrl = sys.syslist[1]
    so = sys.state_offset[1]
    xc = x_op[so:so + ctrl.nstates]
    ulist, _ = sys._compute_static_io(0.0, x_op, u_op)
    uc = ulist[sys.input_offset[1]:sys.input_offset[1] + ctrl.ninputs]
    est = [ctrl.output_labels.index(f"est_{p}") for p in
           ("kp_m", "kv_m", "d_m", "inv_m")]
    nth = 4
    for mode in FREEZINGS:
        f = freeze_at(ctrl, mode, xc, uc)
        du = uc.copy()
        du[ctrl.input_labels.index("x2")] += 0.05      # moves x̄2, so β
        dx = f.dynamics(0.0, xc, du)
        assert np.all(dx[:nth] == 0.0)                 # θ̂ held
        moved = f.output(0.0, xc, du)[est] - f.output(0.0, xc, uc)[est]
        if mode == "integrators":
            assert np.abs(moved).max() > 1e-6          # β stays in the loop
        else:
            assert np.all(moved == 0.0)                # θ̂ + β held
        # ξ dynamics: untouched at the operating point; away from it only
        # the held-estimate variant differs (ĝ and u_cd use held θ̂ + β)
        np.testing.assert_allclose(f.dynamics(0.0, xc, uc)[nth:],
                                   ctrl.dynamics(0.0, xc, uc)[nth:],
                                   rtol=1e-12)
        if mode == "integrators":
            np.testing.assert_allclose(dx[nth:],
                                       ctrl.dynamics(0.0, xc, du)[nth:],
                                       rtol=1e-12)


def _linear_blocks_route(sys, x_op, u_op, mode, cut):
    """Route 2: linearize every block separately, then interconnect."""
    frozen, xo, uo = frozen_loop(sys, x_op, u_op, mode, cut=cut)
    ulist, _ = frozen._compute_static_io(0.0, xo, uo)
    lin_blocks = []
    for blk, io, so in zip(frozen.syslist, frozen.input_offset,
                           frozen.state_offset):
        lb = ct.linearize(blk, xo[so:so + blk.nstates],
                          ulist[io:io + blk.ninputs], copy_names=True,
                          name=blk.name)
        lin_blocks.append(lb)
    lin = iictrl.wiring.rebuild(frozen, lin_blocks, cut=cut)
    return lin


@pytest.mark.parametrize("mode", FREEZINGS)
def test_two_routes_to_the_mds_loop_transfer_agree(mds_point, mode):
    sys, x_op, u_op = mds_point
    cut = {"mds.u": "u_in"}
    fr, xo, uo = frozen_loop(sys, x_op, u_op, mode, cut=cut)
    L1 = loop_transfer(fr, xo, uo, ["u_in"], ["u_c"])
    lin = _linear_blocks_route(sys, x_op, u_op, mode, cut)
    i = lin.input_labels.index("u_in")
    o = lin.output_labels.index("u_c")
    w = np.logspace(-2, 3, 200)
    H1 = np.squeeze(L1(1j * w))
    H2 = -np.array([lin(1j * wk)[o, i] for wk in w])
    # the tolerance; measured agreement is 2.9e-11 relative
    np.testing.assert_allclose(H1, H2, rtol=1e-8)


@pytest.mark.parametrize("mode", FREEZINGS)
def test_frozen_closed_loop_poles_are_those_of_the_broken_loop(mds_point,
                                                               mode):
    sys, x_op, u_op = mds_point
    fr, xo, uo = frozen_loop(sys, x_op, u_op, mode, cut={"mds.u": "u_in"})
    L = loop_transfer(fr, xo, uo, ["u_in"], ["u_c"])
    closed, xc, uc = frozen_loop(sys, x_op, u_op, mode)
    A = ct.linearize(closed, xc, uc).A
    p1 = np.sort_complex(np.linalg.eigvals(A))
    p2 = np.sort_complex(ct.feedback(L, 1).poles())
    np.testing.assert_allclose(p1, p2, atol=1e-6 * np.abs(p1).max())


def test_mds_margins_are_finite_and_stable(mds_point):
    sys, x_op, u_op = mds_point
    for mode in FREEZINGS:
        fr, xo, uo = frozen_loop(sys, x_op, u_op, mode, cut={"mds.u": "u_in"})
        m = loop_margins(loop_transfer(fr, xo, uo, ["u_in"], ["u_c"]))
        assert m["gain_margin"] > 1 and m["phase_margin"] > 0
        assert 0 < m["delay_margin"] < 10 and 0 < m["disk_margin"] < 2


def test_frozen_loop_needs_an_iictrl_loop():
    with pytest.raises(TypeError, match="made by iictrl.closed_loop"):
        frozen_loop(ct.interconnect([iictrl.mds_plant()], inplist=["u"],
                                    outlist=["x1"]), [0, 0], [0],
                    "integrators")
    with pytest.raises(ValueError, match="mode must be one of"):
        freeze_at(mds_closed_loop().syslist[1], "all", np.zeros(6),
                  np.zeros(7))


def test_margins_cli_mds(tmp_path, capsys):
    import json
    from iictrl.cli import main
    assert main(["margins", "--system", "mds", "--json", "--plot",
                 str(tmp_path)]) == 0
    rep = json.loads(capsys.readouterr().out)
    m = rep["margins"]["u"]
    assert m["gain_margin"] > 1 and m["delay_margin"] > 0
    assert (tmp_path / "margins_u.png").stat().st_size > 10_000


@pytest.mark.filterwarnings("ignore::iictrl.adaptive.TheoremAssumptionWarning")
def test_ahv_breaks_at_an_exact_equilibrium():
    """Rigid nominal loop at its trim (an exact equilibrium): the three
    breaks give named loop transfers whose closed loops are the frozen
    closed loop."""
    import dataclasses
    from iictrl.studies import ahv as study
    s = dataclasses.replace(study.AHVSettings(), uncertainty={})
    sys = study.ahv_closed_loop("sigma", s, plant="rigid")
    x0, _ = study.ahv_initial_state(sys, s)
    u0 = np.array([s.V0, s.h0])
    assert np.abs(sys.dynamics(0, x0, u0)).max() < 1e-9
    out = study.ahv_margins("sigma", s, "integrators", (sys, x0, u0, 0.0))
    for name in ("delta_e", "phi", "mimo"):
        assert out[name]["closed_loop_max_real_pole"] < 1e-9, name
        assert 0 < out[name]["disk_margin"] < 2
    assert out["delta_e"]["open_loop_unstable_poles"] >= 1   # short period
    closed, xc, uc = frozen_loop(sys, x0, u0, "integrators")
    A = ct.linearize(closed, xc, uc).A
    fr, xo, uo = frozen_loop(sys, x0, u0, "integrators",
                             cut=study.AHV_BREAKS["mimo"][0])
    L = loop_transfer(fr, xo, uo, *study.AHV_BREAKS["mimo"][1:])
    assert L.input_labels == ["phi_in", "delta_e_in"]
    p1 = np.sort_complex(np.linalg.eigvals(A))
    p2 = np.sort_complex(ct.feedback(L, np.eye(2)).poles())
    np.testing.assert_allclose(p1, p2, atol=1e-6 * np.abs(p1).max())


def test_mds_margins_match_the_hand_written_linear_loop():
    """Adaptation off (θ̂ + β held at the true θ), exact parameters, the
    equilibrium x1 = r = 1: the loop broken at u is, in the filters'
    linear region, the linear system written out below from (30)–(34)
    (the reading of docs/method.md). Its margins must be iictrl's."""
    s = MDSSettings()
    m, kp, kv = s.m, s.k_p, s.k_v
    k1, k2 = s.k1, s.k2
    wx, zx, wu, zu = s.x2_omega, s.x2_zeta, s.u_omega, s.u_zeta
    # states [x1, x2, q1 (x2_c), q2 (x2_c'), xi1, xi2, p1 (u_c), p2 (u_c')]
    # x2cd = −k1 x1;  u_cd = m(−k2 (x2 − q1) + (kp x1 + kv x2)/m + q2
    #                         − (x1 − xi1))
    ucd = np.array([kp - m, kv - m * k2, m * k2, m, m, 0.0, 0.0, 0.0])
    A = np.zeros((8, 8))
    B = np.zeros((8, 1))
    A[0, 1] = 1.0
    A[1, 0], A[1, 1], B[1, 0] = -kp / m, -kv / m, 1.0 / m
    A[2, 3] = 1.0
    A[3, 0], A[3, 2], A[3, 3] = -wx ** 2 * k1, -wx ** 2, -2 * zx * wx
    A[4, 0], A[4, 2], A[4, 4], A[4, 5] = k1, 1.0, -k1, 1.0
    A[5, :] = -ucd / m
    A[5, 5] += -k2
    A[5, 6] += 1.0 / m
    A[6, 7] = 1.0
    A[7, :] = wu ** 2 * ucd
    A[7, 6] += -wu ** 2
    A[7, 7] += -2 * zu * wu
    C = np.zeros((1, 8))
    C[0, 6] = -1.0                       # L = −u_c/u_in
    L_hand = ct.ss(A, B, C, 0)

    sys = mds_closed_loop("pure", s)
    truth = s.true_parameters()
    x_op = iictrl.initial_state(sys, {
        "prefilter.x_d": 1.0, "mds.x1": 1.0,
        **{f"ctrl.thetahat_{p[4:]}": v for p, v in truth.items()}})
    u_op = np.array([1.0, 0.0])
    assert np.abs(sys.dynamics(0.0, x_op, u_op)).max() < 1e-12
    fr, xo, uo = frozen_loop(sys, x_op, u_op, "estimates",
                             cut={"mds.u": "u_in"})
    L = loop_transfer(fr, xo, uo, ["u_in"], ["u_c"])
    w = np.logspace(-2, 3, 300)
    np.testing.assert_allclose(np.squeeze(L(1j * w)),
                               np.squeeze(L_hand(1j * w)), rtol=1e-7)
    a, b = loop_margins(L), loop_margins(L_hand)
    for key in ("gain_margin", "phase_margin", "delay_margin",
                "disk_margin"):
        assert a[key] == pytest.approx(b[key], rel=1e-6), key


# --- margins read correctly: delay and gain margins hit the boundary ------

def _closes_stable(L):
    return bool(np.max(ct.feedback(L, 1).poles().real) < 1e-9)


def test_delay_margin_counts_a_negative_phase_crossover_with_a_full_turn():
    """A stable loop with two gain crossovers, PM = −43.6° at 0.49 rad/s
    and +113° at 12.8 rad/s: the delay margin is set by the second; the
    closed loop with a Padé delay is stable just below it and unstable
    just above."""
    L = ct.ss(ct.tf(13.2 * np.poly([-0.1, 0.3]), np.poly([-1.5, -0.7,
                                                          -2.8])))
    _, pm, _, _, wgc, _ = ct.stability_margins(L, returnall=True)
    assert min(pm) < -40 and len(wgc) == 2
    m = loop_margins(L)
    expected = min(np.deg2rad(p % 360) / w for p, w in zip(pm, wgc))
    assert m["delay_margin"] == pytest.approx(expected, rel=1e-12)
    assert m["delay_margin_frequency"] == pytest.approx(max(wgc))
    for f, stable in ((0.97, True), (1.03, False)):
        num, den = ct.pade(f * m["delay_margin"], 10)
        assert _closes_stable(L * ct.tf(num, den)) is stable, f


@pytest.fixture(scope="module")
def ahv_rigid_trim():
    """Rigid nominal AHV loop at its trim: an exact equilibrium for every
    σ and r (x̄ = 0, θ̂ = θ0), so no settling run is needed."""
    import dataclasses
    import warnings
    from iictrl.studies import ahv as study
    s = dataclasses.replace(study.AHVSettings(), uncertainty={})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        point = study.ahv_operating_point("sigma", s, plant="rigid",
                                          at="trim")
    assert point[3] < 1e-9
    return s, point


@pytest.mark.filterwarnings("ignore::iictrl.adaptive.TheoremAssumptionWarning")
@pytest.mark.parametrize("freeze", ["integrators", "none"])
def test_ahv_margins_are_where_stability_is_lost(ahv_rigid_trim, freeze):
    """Scaling L by its gain margins, or delaying it by its delay margin
    (±3 %), moves the frozen closed loop across the stability boundary."""
    from iictrl.studies import ahv as study
    _, point = ahv_rigid_trim
    loops = study.ahv_loop_transfers(*point[:3], freeze)
    for name in ("delta_e", "phi"):
        L = loops[name]
        m = loop_margins(L)
        assert _closes_stable(L), name
        for g in (m["gain_margin_lower"], m["gain_margin_upper"]):
            if 0 < g < np.inf:
                inside = g * (1.03 if g < 1 else 0.97)
                outside = g * (0.97 if g < 1 else 1.03)
                assert _closes_stable(inside * L), (name, g)
                assert not _closes_stable(outside * L), (name, g)
        for f, stable in ((0.97, True), (1.03, False)):
            num, den = ct.pade(f * m["delay_margin"], 8)
            assert _closes_stable(L * ct.tf(num, den)) is stable, (name, f)


@pytest.mark.filterwarnings("ignore::iictrl.adaptive.TheoremAssumptionWarning")
def test_unfrozen_linearization_is_the_adaptive_loop(ahv_rigid_trim):
    """freeze='none' leaves the controllers as they are: the closed loop's
    Jacobian is the original loop's, and the poles of feedback(L) are its
    eigenvalues. With σ > 0 every θ̂ direction decays (no zero
    eigenvalue); the integrator freezing has one zero per estimate."""
    from iictrl.studies import ahv as study
    s, (sys, x0, u0, _) = ahv_rigid_trim
    A0 = ct.linearize(sys, x0, u0).A
    closed, xc, uc = frozen_loop(sys, x0, u0, "none")
    np.testing.assert_allclose(ct.linearize(closed, xc, uc).A, A0,
                               atol=1e-9 * np.abs(A0).max())
    L = study.ahv_loop_transfers(sys, x0, u0, "none")["mimo"]
    p1 = np.sort_complex(np.linalg.eigvals(A0))
    p2 = np.sort_complex(ct.feedback(L, np.eye(2)).poles())
    np.testing.assert_allclose(p1, p2, atol=1e-6 * np.abs(p1).max())
    n_theta = sum("thetahat" in n for n in sys.state_labels)
    assert n_theta > 0
    assert np.max(np.real(p1)) < 0
    fr, xi, ui = frozen_loop(sys, x0, u0, "integrators")
    ev = np.linalg.eigvals(ct.linearize(fr, xi, ui).A)
    assert np.sum(np.abs(ev) < 1e-9) >= n_theta


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::iictrl.adaptive.TheoremAssumptionWarning")
def test_margin_sweep_at_trim_depends_on_what_each_freezing_keeps(
        ahv_rigid_trim):
    """At the trim x̄ = 0: held estimates are θ0 whatever σ and r are, so
    the 'estimates' loop does not change; σ does not enter with the
    integrators frozen (only r, through β = rΦx̄); the live loop
    ('none') depends on both."""
    from iictrl.studies import ahv as study
    s, _ = ahv_rigid_trim
    rows = study.ahv_margin_sweep((0.25, 4.0), (0.25, 4.0), s,
                                  plant="rigid", at="trim", grid=True)
    assert len(rows) == 4 * 3 * 3
    assert {r["status"] for r in rows} == {"ok"}

    def col(fz, key, loop="delta_e"):
        return {(r["sigma_scale"], r["r_scale"]): r[key] for r in rows
                if r["freeze"] == fz and r["loop"] == loop}
    est = col("estimates", "disk_margin")
    assert max(est.values()) - min(est.values()) < 1e-9
    integ = col("integrators", "disk_margin")
    for rs in (0.25, 4.0):
        assert integ[(0.25, rs)] == pytest.approx(integ[(4.0, rs)],
                                                  rel=1e-9)
    assert abs(integ[(1 / 4, 0.25)] - integ[(1 / 4, 4.0)]) > 1e-3
    live = col("none", "disk_margin")
    assert len({round(v, 6) for v in live.values()}) == 4
    with pytest.raises(ValueError, match="r_scales"):
        study.ahv_margin_sweep((1.0,), (0.0,), s, plant="rigid", at="trim")
    with pytest.raises(ValueError, match="freezes"):
        study.ahv_margin_sweep((1.0,), (1.0,), s, plant="rigid", at="trim",
                               freezes=("all",))


def test_mds_margin_sweep_rows():
    from iictrl.studies.mds import mds_margin_sweep
    rows = mds_margin_sweep(sigma_scales=(1.0,), r_scales=(1.0, 4.0))
    assert [(r["sigma_scale"], r["r_scale"], r["freeze"]) for r in rows] \
        == [(1.0, 1.0, "integrators"), (1.0, 1.0, "estimates"),
            (1.0, 4.0, "integrators"), (1.0, 4.0, "estimates")]
    assert all(r["loop"] == "u" and r["closed_loop_stable"] for r in rows)
    # a 4x adaptation gain costs gain margin (β = rΦx̄ acts faster)
    assert rows[2]["gain_margin_dB"] < rows[0]["gain_margin_dB"] - 3


# --- operating points -----------------------------------------------------

def test_state_at_interpolates_a_response(mds_point):
    sys = mds_closed_loop("sigma", MDSSettings())
    T = np.linspace(0, 2, 21)
    resp = iictrl.simulate(sys, T, {"r": 1.0})
    x, u = iictrl.margins.state_at(resp, T[7])
    np.testing.assert_array_equal(x, resp.states[:, 7])
    np.testing.assert_array_equal(u, resp.inputs[:, 7])
    x, _ = iictrl.margins.state_at(resp, 0.5 * (T[3] + T[4]))
    np.testing.assert_allclose(x, 0.5 * (resp.states[:, 3]
                                         + resp.states[:, 4]))
    with pytest.raises(ValueError, match=r"t must lie in \[0, 2\] s"):
        iictrl.margins.state_at(resp, 2.5)


@pytest.mark.filterwarnings("ignore::iictrl.adaptive.TheoremAssumptionWarning")
def test_refine_equilibrium_returns_to_the_trim(ahv_rigid_trim, rng):
    from iictrl.margins import refine_equilibrium
    _, (sys, x0, u0, _) = ahv_rigid_trim
    scale = np.maximum(np.abs(x0), 1e-3)
    guess = x0 + 1e-6 * scale * rng.standard_normal(x0.size)
    x_eq, res = refine_equilibrium(sys, guess, u0)
    assert res < 1e-8
    np.testing.assert_allclose(x_eq, x0, atol=1e-6 * scale.max())
    with pytest.raises(ValueError, match="no equilibrium of"):
        refine_equilibrium(sys, x0 + 0.3 * scale, u0, passes=1, tol=1e-30)


# --- table, JSON, plots, CLI ------------------------------------------------

def test_margins_table_is_flat_and_json_is_standard():
    import json
    from iictrl.margins import TABLE_COLUMNS, jsonable, margins_table
    L1 = ct.ss(ct.tf([4], [1, 2, 1]))            # no phase crossover
    m = {"a": loop_margins(L1), "b": loop_margins(ct.append(L1, L1)),
         "operating_point_residual": 0.0}
    rows = margins_table(m, case="x")
    assert [r["loop"] for r in rows] == ["a", "b"]
    assert list(rows[0]) == ["loop", "case", *TABLE_COLUMNS]
    assert rows[0]["gain_margin_upper_dB"] == np.inf
    assert np.isnan(rows[1]["phase_margin"])      # MIMO: disk margins only
    text = json.dumps(jsonable(rows), allow_nan=False)
    back = json.loads(text)
    assert back[0]["gain_margin_upper_dB"] == "inf"
    assert back[1]["phase_margin"] is None
    assert jsonable(np.array([1 + 2j])) == [{"re": 1.0, "im": 2.0}]


def test_loop_margin_plots(tmp_path):
    import matplotlib
    matplotlib.use("Agg")
    from iictrl.plotting import plot_loop_margins
    L1 = ct.ss(ct.tf([4], [1, 2, 1]) * ct.tf([1], [0.1, 1]))
    for L in (L1, ct.append(L1, L1)):
        fig = plot_loop_margins(L, loop_margins(L), title="t")
        fig.savefig(tmp_path / "f.png")
        assert len(fig.axes) == (3 if L.ninputs == 1 else 1)


@pytest.mark.filterwarnings("ignore::iictrl.adaptive.TheoremAssumptionWarning")
def test_margins_cli_ahv_at_trim(tmp_path, capsys):
    import json
    from iictrl.cli import main
    assert main(["margins", "--plant", "rigid", "--at", "trim", "--freeze",
                 "none", "--json", "--plot", str(tmp_path)]) == 0
    rep = json.loads(capsys.readouterr().out,
                     parse_constant=lambda c: pytest.fail(c))
    assert set(rep["margins"]) == {"delta_e", "phi", "mimo"}
    assert rep["margins"]["delta_e"]["closed_loop_max_real_pole"] < 0
    for name in ("delta_e", "phi", "mimo"):
        assert (tmp_path / f"margins_{name}.png").exists()
    assert main(["margins", "--plant", "rigid", "--at", "trim"]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[1].split()[:3] == ["loop", "GM", "[dB]"]


@pytest.mark.parametrize("L", [
    ct.tf(13.2 * np.poly([-0.1, 0.3]), np.poly([-1.5, -0.7, -2.8])),
    ct.tf([4], [1, 2, 1]) * ct.tf([1], [0.1, 1]),
    ct.tf([20, 40, 20], [1, 0.5, 0.1, 0]) * ct.tf([1], [0.1, 1])
    * ct.tf([1], [1, -0.2]),
    ct.tf([2], [1, -1]) * ct.tf([1], [0.05, 1]) ** 2,
], ids=["two-gain-crossovers", "lag", "integrator-unstable", "unstable-pole"])
def test_crossovers_equal_stability_margins_on_low_order_loops(L):
    from iictrl.margins import crossovers
    gm, pm, _, wpc, wgc, _ = ct.stability_margins(L, returnall=True)
    w_gc, pm2, w_pc, gm2 = crossovers(ct.ss(L))
    keep = np.asarray(wpc) > 0      # iictrl reports ω = 0 only for L(0) < 0
    np.testing.assert_allclose(np.sort(w_gc), np.sort(wgc), rtol=1e-8)
    np.testing.assert_allclose(np.sort(pm2), np.sort(pm), rtol=1e-7,
                               atol=1e-7)
    np.testing.assert_allclose(np.sort(w_pc[w_pc > 0]),
                               np.sort(np.asarray(wpc)[keep]), rtol=1e-8)
    np.testing.assert_allclose(np.sort(gm2[w_pc > 0]),
                               np.sort(np.asarray(gm)[keep]), rtol=1e-7)


def test_margins_are_at_the_top_level_with_the_documented_types():
    """iictrl.loop_margins is iictrl.margins.loop_margins; the crossover
    of each margin is a frequency [rad/s], every crossover in the plural
    keys, and the stability flag is a bool."""
    import iictrl
    import iictrl.margins as mg
    for name in ("loop_margins", "loop_transfer", "frozen_loop",
                 "disk_margin", "margins_table"):
        assert getattr(iictrl, name) is getattr(mg, name)
    s = ct.tf([1], [1, 2, 1])
    L = ct.ss(4 * s * ct.tf([1], [0.1, 1]))       # 4 / ((s+1)² (0.1s+1))
    m = iictrl.loop_margins(L)
    gm, pm, _, wpc, wgc, _ = ct.stability_margins(L)
    assert isinstance(m["gain_crossover"], float)
    assert isinstance(m["phase_crossover"], float)
    assert m["gain_crossover"] == pytest.approx(wgc, rel=1e-6)
    assert m["phase_crossover"] == pytest.approx(wpc, rel=1e-6)
    assert m["gain_crossovers"] == [pytest.approx(wgc, rel=1e-6)]
    assert m["closed_loop_stable"] is True
    assert m["gain_margin"] == pytest.approx(gm, rel=1e-6)
    f"{m['gain_crossover']:.3g} rad/s"           # the format that crashed


def test_the_settled_ahv_point_on_the_numba_backend_is_the_same_point():
    """ahv_operating_point(backend='numba') settles with the compiled RK45,
    which takes scipy's steps: the same point to 1e-6 of each state's
    scale, and the same residual to 1e-6 of the residual's scale."""
    pytest.importorskip("numba")
    from iictrl.studies import ahv
    kw = dict(settle=4.0, plant="rigid")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        a = ahv.ahv_operating_point("sigma", ahv.AHVSettings(), **kw)
        b = ahv.ahv_operating_point("sigma", ahv.AHVSettings(), **kw,
                                    backend="numba")
    assert type(b[0]) is type(a[0])          # the loop itself, to linearize
    scale = np.abs(a[1]) + 1e-3
    assert np.max(np.abs(b[1] - a[1]) / scale) < 1e-6
    np.testing.assert_array_equal(a[2], b[2])
    assert b[3] == pytest.approx(a[3], rel=1e-6, abs=1e-9)
    assert a[3] > 1e-6            # 4 s is not settled: the test could fail


def test_a_saturated_operating_point_has_no_margins_and_says_why():
    """At an operating point where the command filter is at its magnitude
    limit, loop_transfer and loop_margins returned GM = PM = DM = inf and
    a stable closed loop for every freeze mode (L(s) is identically zero;
    issue 34). Now: an error naming the filter, or, when asked to
    linearize anyway, an error saying L is zero. A user's plant (the
    tests' velocity loop), not the MDS or AHV."""
    import sys
    import os
    sys.path.insert(0, os.path.dirname(__file__))
    from test_fastsys import _loop
    from iictrl.filters import active_limits
    loop = _loop()
    x = iictrl.initial_state(loop)
    assert active_limits(loop, x, [0.0]) == []
    x[loop.state_labels.index("prefilter_v_d")] = 50.0    # far beyond ±2
    (hit,) = active_limits(loop, x, [50.0])
    assert (hit["filter"], hit["channel"], hit["limit"], hit["bound"]) == (
        "u_filter", "u_cd", "magnitude", 2.0)
    for mode in FREEZINGS:
        fr, xo, uo = frozen_loop(loop, x, [50.0], mode,
                                 cut={"act.u_c": "u_in"})
        with pytest.raises(ValueError, match=r"saturates command filter "
                                             r"'u_filter' \(u_cd: magnitude "
                                             r"limit 2, at 33\.4"):
            loop_transfer(fr, xo, uo, ["u_in"], ["u_c"])
        with pytest.raises(ValueError, match="identically zero"):
            loop_transfer(fr, xo, uo, ["u_in"], ["u_c"],
                          allow_saturated=True)
    with pytest.raises(ValueError, match="identically zero"):
        loop_margins(ct.ss([[-1.0]], [[0.0]], [[1.0]], [[0.0]]))
