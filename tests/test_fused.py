"""The numba backend of compile_system (iictrl.backends.fused and
iictrl.backends.kernels).

Each kernel is the equation of its numpy block, so the fused right-hand
side must equal the numpy compiled path at random points to rounding
(1e-12 relative: different but equivalent orders of floating-point
operations, e.g. a ** 3 against a * a * a). Whole Fig. 2 and Fig. 5 runs
are checked against `input_output_response` in test_compiled, with the
same bounds for both backends.
"""

import warnings

import numpy as np
import pytest
import control as ct

pytest.importorskip("numba")

import iictrl                                               # noqa: E402
from iictrl.studies.compare import LAWS, mds_law_loop               # noqa: E402
from iictrl.backends.compiled import compile_system                  # noqa: E402
from iictrl.backends.fused import FusedSystem     # noqa: E402
from iictrl.backstepping import controller_law              # noqa: E402
from iictrl.studies import ahv as study                     # noqa: E402
from iictrl.studies.mds import MDSSettings, mds_closed_loop  # noqa: E402


@pytest.fixture(scope="module")
def ahv():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        s = study.AHVSettings()
        loops = {(law, plant): study.ahv_closed_loop(law, s, plant=plant)
                 for law in ("sigma", "pure")
                 for plant in ("flexible", "rigid")}
        x0 = {k: study.ahv_initial_state(v, s)[0] for k, v in loops.items()}
    return s, loops, x0


def _parity(sys, x0, u, rng, spread, n=8):
    """Fused against numpy compiled: derivatives and outputs."""
    fast = compile_system(sys, backend="numba")
    slow = compile_system(sys)
    assert isinstance(fast, FusedSystem)
    for _ in range(n):
        x = x0 + spread * rng.standard_normal(x0.size) * (np.abs(x0) + 0.1)
        for a, b in ((fast._rhs(0.7, x, u), slow._rhs(0.7, x, u)),
                     (fast._out(0.7, x, u), slow._out(0.7, x, u))):
            scale = np.maximum(np.abs(b), 1e-3 * np.max(np.abs(b)))
            assert np.max(np.abs(a - b) / scale) < 1e-12
    return fast, slow


@pytest.mark.parametrize("law", LAWS)
def test_every_mds_law_matches_the_numpy_path(law, rng):
    """All eight laws: σ, pure, switching σ, e-mod, dead zone, projection,
    and the Lyapunov baseline (with and without σ)."""
    sys = mds_law_loop(law)
    x0 = iictrl.initial_state(sys)
    _parity(sys, x0, np.array([1.0, 0.3]), rng, 0.3)


@pytest.mark.parametrize("key", [("sigma", "flexible"), ("pure", "flexible"),
                                 ("sigma", "rigid")])
def test_ahv_loops_match_the_numpy_path(ahv, key, rng):
    s, loops, x0 = ahv
    sys = loops[key]
    u = np.array([s.V0 + 50, s.h0 + 500, 0.1, -0.2])[:sys.ninputs]
    _parity(sys, x0[key], u, rng, 1e-3)


@pytest.mark.parametrize("freeze", ["integrators", "estimates"])
def test_frozen_controllers_match_the_numpy_path(freeze, rng):
    """The freeze modes of iictrl.margins are honoured by the kernel."""
    sys = mds_closed_loop("sigma")
    law = next(controller_law(b) for b in sys.syslist if b.name == "ctrl")
    x0 = iictrl.initial_state(sys)
    law.freeze = freeze
    law.frozen_estimates = [st.theta_hat0 + 0.1 for st in law.steps]
    try:
        fast, _ = _parity(sys, x0, np.array([1.0, 0.0]), rng, 0.3)
        rows = [i for i, n in enumerate(sys.state_labels)
                if n.startswith("ctrl_thetahat")]
        assert np.all(fast._rhs(0.0, x0 + 0.2, np.ones(2))[rows] == 0.0)
    finally:
        law.freeze, law.frozen_estimates = None, None


def test_controller_layout_is_the_documented_one():
    """Spot-check of the law's layout against the IIController's own
    indices (the layout ii_law reads)."""
    from iictrl.backstepping import STEP_INTS, STEP_FLOATS
    sys = mds_closed_loop("sigma")
    law = next(controller_law(b) for b in sys.syslist if b.name == "ctrl")
    lay, p = law.layout()
    assert list(lay[:4]) == [2, 0, len(law.states), len(law.outputs)]
    st = law.steps[1]
    q = 4 + STEP_INTS
    assert list(lay[q:q + 10]) == [st.i_xi, st.i_state, st.i_cmd,
                                   st.i_cmd_dot, st.i_next_cmd,
                                   st.i_next_state, st.sl_theta.start,
                                   st.nest, st.p1, st.p2]
    po = lay[q + 17]
    np.testing.assert_array_equal(p[po:po + 2], [st.k, st.g_min])
    np.testing.assert_array_equal(p[po + STEP_FLOATS:po + STEP_FLOATS
                                    + st.nest], st.r)
    np.testing.assert_array_equal(
        p[po + STEP_FLOATS + st.nest:po + STEP_FLOATS + 2 * st.nest],
        st.sigma)


def test_run_parameters_reach_the_kernels(ahv, rng):
    """A per-run parameter set (ΔC of the AHV, the MDS mass) is the one the
    fused function uses."""
    sys = mds_closed_loop("sigma")
    fast = compile_system(sys, backend="numba")
    slow = compile_system(sys)
    x = iictrl.initial_state(sys) + 0.2
    u = np.array([1.0, 0.5])
    before = fast._rhs(0.0, x, u)
    for c in (fast, slow):
        c.set_params({"mds": {"m": 7.5}})
    np.testing.assert_allclose(fast._rhs(0.0, x, u), slow._rhs(0.0, x, u),
                               rtol=1e-13)
    assert not np.allclose(fast._rhs(0.0, x, u), before)

    s, loops, x0s = ahv
    key = ("sigma", "flexible")
    sys = loops[key]
    fast = compile_system(sys, backend="numba")
    slow = compile_system(sys)
    p = sys.syslist[[b.name for b in sys.syslist].index("ahv")].params["ahv"]
    draw = p.with_uncertainty({"CM_de": 0.3, "CL_alpha": -0.2,
                               "CT_phi": 0.1})
    for c in (fast, slow):
        c.set_params({"ahv": {"ahv": draw}})
    u = np.array([s.V0 + 50, s.h0 + 500, 0.1, -0.2])
    x = x0s[key] * (1 + 1e-3 * rng.standard_normal(x0s[key].size))
    np.testing.assert_allclose(fast._rhs(0.0, x, u), slow._rhs(0.0, x, u),
                               rtol=1e-11, atol=1e-12)


def test_the_guards_give_the_numpy_paths_errors():
    """ĝ below its guard at t = 0 (θ̂(1/m) = 0): the same
    VanishingEffectivenessError, naming block and signal; a non-finite
    derivative: NonFiniteSignalError (a non-finite parameter is refused
    before the run)."""
    sys = mds_closed_loop("sigma")
    fast = compile_system(sys, backend="numba")
    x0 = iictrl.initial_state(sys)
    j = sys.state_labels.index("ctrl_thetahat_inv_m")
    x0[j] = 0.0
    T = np.linspace(0, 0.2, 21)
    with pytest.raises(iictrl.VanishingEffectivenessError) as err:
        iictrl.simulate(fast, T, {"r": 1.0}, x0)
    assert err.value.block == "ctrl" and err.value.signal == "ghat_x2"
    assert err.value.t == 0.0
    with pytest.raises(ValueError, match="block 'mds': d must be finite"):
        fast.set_params({"mds": {"d": np.inf}})
    # finite parameters whose derivative overflows: (u + d)/m = inf
    fast.set_params({"mds": {"m": 1e-300, "d": 1e10}})
    with pytest.raises(iictrl.NonFiniteSignalError, match="not finite"), \
            np.errstate(over="ignore"):
        iictrl.simulate(fast, T, {"r": 1.0})


def test_blocks_without_kernels_are_named():
    from iictrl.backstepping import StrictFeedbackModel, StrictFeedbackStep
    sys = mds_closed_loop("sigma")
    plant = next(b for b in sys.syslist if b.name == "mds")
    bare = ct.nlsys(plant.updfcn, plant.outfcn, inputs=plant.input_labels,
                    outputs=plant.output_labels, states=plant.state_labels,
                    params=plant.params, name="mds")
    loop = iictrl.closed_loop([bare if b.name == "mds" else b
                               for b in sys.syslist],
                              aliases={"mds.u": "u_c"},
                              inputs=sys.input_labels, name="bare")
    with pytest.raises(ValueError, match="block 'mds' declares no numba"):
        compile_system(loop, backend="numba")
    with pytest.raises(ValueError, match="backend must be"):
        compile_system(sys, backend="cuda")
    # a regressor without a kernel: a lambda in place of φ_1 of the MDS
    m = MDSSettings()
    model = StrictFeedbackModel(steps=[
        StrictFeedbackStep(state="x1", theta2=("g1",), known={"g1": 1.0}),
        StrictFeedbackStep(state="x2", theta1=("kp_m", "kv_m", "d_m"),
                           phi1=lambda s: [-s["x1"], -s["x2"], 1.0],
                           theta2=("inv_m",))], input="u")
    gains = [iictrl.StepGains(k=m.k1),
             iictrl.StepGains(k=m.k2, r=m.r, sigma=m.sigma,
                              theta_hat0=m.theta_hat0)]
    ctrl = iictrl.ii_controller(model, gains, name="ctrl")
    loop = iictrl.closed_loop([ctrl if b.name == "ctrl" else b
                               for b in sys.syslist],
                              aliases={"mds.u": "u_c"},
                              inputs=sys.input_labels, name="lambda")
    with pytest.raises(ValueError, match=r"step 2 \(x2\): the phi1 "
                       r"callable .* declares no numba kernel"):
        compile_system(loop, backend="numba")


def test_the_source_depends_on_structure_only():
    """Two gain sets of one structure share the generated module (and so
    numba's cache); the numbers travel in the parameter vector. The
    modification of the law is structure: its straight-line code is
    another (its parameters are not in the source either)."""
    a = compile_system(mds_law_loop("ii-sigma"), backend="numba")
    b = compile_system(mds_law_loop("ii-pure"), backend="numba")
    c = compile_system(mds_law_loop("ii-emod"), backend="numba")
    assert a.source_path == b.source_path
    assert not np.array_equal(a._P, b._P)
    assert c.source_path != a.source_path
    for cs in (a, c):
        with open(cs.source_path) as fh:
            text = fh.read()
        gains = cs._P[np.abs(cs._P) > 1e-3]
        # no gain is written as a literal (the module reads P)
        assert not any(repr(float(g)) in text for g in gains
                       if float(g) not in (1.0, 2.0, 0.5))



def _joined_blocks(cs):
    """Names of the blocks whose update the generated single-case source
    computes with their outputs (not in its closing update section)."""
    import re
    with open(cs.source_path) as fh:
        text = fh.read()
    body = text[text.index("def evaluate("):]
    # the closing section: the blocks' updates after every output
    head, _, tail = body.partition("\n    if want_dx:\n        # block")
    late = set(re.findall(r"^        # block \d+: '(\w+)'$",
                          "        # block" + tail, re.M))
    together = set()
    for seg in re.split(r"^    # block \d+: ", head, flags=re.M)[1:]:
        name, kind = re.match(r"'(\w+)' \((\w+)\)", seg).groups()
        if kind != "ii" and "\n    if want_dx:\n" in seg:
            together.add(name)
    return together, late


def test_a_block_whose_inputs_are_known_runs_output_and_update_together(
        monkeypatch, rng):
    """A block whose inputs all come from blocks before it (or from
    outside) has its output and update traced on one tape, in one piece
    of code (what both compute is computed once); one that reads a later
    block's output (a command filter reading the controller) keeps its
    update in the closing section, after every output. The numbers are
    those of the separate form, bit for bit."""
    from iictrl.backends import fused
    loop = mds_law_loop("ii-sigma")
    joined = compile_system(loop, backend="numba")
    together, late = _joined_blocks(joined)
    assert together == {"prefilter"}
    assert {"x2_filter", "u_filter"} <= late and "prefilter" not in late
    monkeypatch.setattr(fused, "_emit_joined", lambda *a: False)
    apart = compile_system(loop, backend="numba")
    assert apart.source_path != joined.source_path
    assert _joined_blocks(apart)[0] == set()
    x0 = iictrl.initial_state(loop)
    for _ in range(5):
        x = x0 + rng.standard_normal(x0.size)
        u = rng.standard_normal(2)
        assert np.array_equal(joined._rhs(0.3, x, u), apart._rhs(0.3, x, u))
        assert np.array_equal(joined._out(0.3, x, u), apart._out(0.3, x, u))


@pytest.mark.parametrize("hold", ["linear", "zoh"])
def test_the_compiled_integrator_takes_scipys_steps(hold, monkeypatch):
    """The whole RK45 run in compiled code (iictrl.backends.integrators)
    against scipy's RK45 stepping the same fused right-hand side, on the Fig. 2
    loop (1 s of the noise-free case, then a rate-limited transient): the
    same method and step control, so the same states to 1e-6 of each
    state's range (rounding moves the step choices where the command
    filters' limits switch) and as many evaluations within 2 %."""
    sys = mds_closed_loop("sigma")
    fast = compile_system(sys, backend="numba")
    T = np.linspace(0, 8, 161)
    U = {"r": np.where(T < 1, 0.0, 1.0)}
    calls = []
    resp = iictrl.simulate(fast, T, U, hold=hold)
    stats = fast._run_rk45(T, iictrl.simulation.input_array(fast, T, U),
                           np.full((fast.nstates, len(T)), np.nan), hold,
                           1e-8, 1e-10, np.inf,
                           x0=iictrl.initial_state(sys))
    real = FusedSystem._rhs

    def counted(self, t, x, u):
        calls.append(t)
        return real(self, t, x, u)
    monkeypatch.setattr(FusedSystem, "_run_rk45", None)
    monkeypatch.setattr(FusedSystem, "_rhs", counted)
    ref = iictrl.simulate(fast, T, U, hold=hold)
    rng = np.ptp(ref.states, axis=1)[:, None]
    err = np.abs(resp.states - ref.states) / np.where(rng > 0, rng, 1.0)
    assert err.max() < 1e-6
    assert abs(stats["nfev"] - len(calls)) <= 0.02 * len(calls)


def test_kernels_named_by_string_still_work_with_a_deprecation():
    from iictrl.backends import kernels
    from iictrl.backends.fused import _resolve
    with pytest.warns(DeprecationWarning, match="pass the function itself"):
        fun = _resolve("iictrl.backends.kernels:states_output",
                       "block 'x' output")
    assert fun is kernels.states_output
    with pytest.raises(ValueError, match="a kernel is a function"):
        _resolve("iictrl.backends.kernels.states_output", "block 'x' output")


def _ahv_draws(ahv):
    """The flexible σ loop and 4 cases of ±40 % ΔC over 6 s, one of which
    loses the vehicle at 2.55 s: (loop, T, U, X0, params)."""
    from iictrl.studies.campaign import draw_uncertainty
    from iictrl.plants.ahv import calibrate_flexible
    s, loops, x0 = ahv
    draws = [draw_uncertainty(0, c, 0.4) for c in range(4)]
    params = {"ahv": {"ahv": calibrate_flexible().with_uncertainty_batch(
        draws)}}
    T = np.arange(0, 6.0 + 1e-9, 0.05)
    U = {"V_r": s.V0 + s.dV, "h_r": s.h0 + s.dh}
    X0 = np.repeat(x0[("sigma", "flexible")][None], 4, axis=0)
    return loops[("sigma", "flexible")], T, U, X0, params


def test_numba_batches_equal_the_numpy_path(ahv):
    """simulate_batch on the fused loop (iictrl.backends.integrators.rk4_batch,
    the cases on threads) against the numpy batch path: per-case ΔC
    draws of ±40 %, one of which loses the vehicle at 2.55 s. The same
    cases fail, at the same time, with the same error (type, block,
    signal); the others' outputs agree to 1e-9 of each signal's range
    (the kernels differ from the numpy blocks by rounding)."""
    from iictrl.studies.campaign import _RECORDED
    sys, T, U, X0, params = _ahv_draws(ahv)
    runs = {}
    for backend in ("numpy", "numba"):
        cs = compile_system(sys, backend=backend)
        runs[backend] = iictrl.simulate_batch(
            cs, T, U, X0, dt=0.01, outputs=_RECORDED, params=params)
    a, b = runs["numba"], runs["numpy"]
    assert a.status == b.status and "failed" in a.status
    np.testing.assert_array_equal(a.failed_at, b.failed_at)
    for ea, eb in zip(a.errors, b.errors):
        assert type(ea) is type(eb)
        if ea is not None:
            assert (ea.block, ea.signal) == (eb.block, eb.signal)
            assert ea.t == pytest.approx(eb.t, abs=1e-12)
    ok = [k for k, st in enumerate(a.status) if st == "ok"]
    rng = np.ptp(b.outputs[ok], axis=2, keepdims=True)
    err = np.abs(a.outputs[ok] - b.outputs[ok]) / np.where(rng > 0, rng, 1)
    assert np.nanmax(err) < 1e-9
    np.testing.assert_array_equal(np.isnan(a.outputs), np.isnan(b.outputs))
    np.testing.assert_allclose(a.states[ok], b.states[ok], rtol=1e-9,
                               atol=1e-9)


def test_numba_batches_of_one_thread_and_many_agree():
    """The cases' slices on threads do not change a case (MDS, per-case
    noise and initial states, zero-order hold)."""
    from iictrl.studies.mds import mds_noise
    sys = mds_closed_loop("sigma")
    fast = compile_system(sys, backend="numba")
    T, _ = mds_noise(0, horizon=0.5)
    noise = np.array([mds_noise(k, horizon=0.5)[1] for k in range(5)])
    X0 = np.repeat(iictrl.initial_state(sys)[None], 5, axis=0)
    X0[:, 0] += np.linspace(-0.1, 0.1, 5)
    U = {"r": 1.0, "Delta": noise}
    outs = []
    for threads in (1, 3):
        cs = fast
        Xs, Y, status, errors, failed = cs._simulate_batch(
            T, _batch_inputs(cs, T, U, 5), X0.T.copy(), 5,
            np.ones(len(T) - 1, np.int64), True,
            cs._params, np.arange(cs.noutputs), threads=threads)
        assert status == ["ok"] * 5
        outs.append((Xs, Y))
    np.testing.assert_array_equal(outs[0][0], outs[1][0])
    ref = iictrl.simulate_batch(compile_system(sys), T, U, X0)
    np.testing.assert_allclose(outs[0][0], ref.states, rtol=1e-10,
                               atol=1e-12)


def _batch_inputs(cs, T, U, n):
    out = np.zeros((n, cs.ninputs, len(T)))
    for key, val in U.items():
        out[:, cs.input_labels.index(key), :] = val
    return out


def _allocations_per_call(fused, x, u, n=50):
    """NRT allocations per call of a generated right-hand side, called
    through its C pointer as the integrators call it."""
    from numba import njit
    from numba.core.runtime import _nrt_python, rtsys

    @njit
    def calls(rhs, n, x, u, P, I, z, dx):
        ok = 0
        for _ in range(n):
            ok += rhs(0.3, x.ctypes, u.ctypes, P.ctypes, I.ctypes, 1,
                      z.ctypes, dx.ctypes)
        return ok

    z, dx = np.empty(fused._nbuf), np.empty(fused.nstates)
    rhs = fused._module.evaluate_c()
    x, u = np.ascontiguousarray(x, float), np.ascontiguousarray(u, float)
    assert calls(rhs, 1, x, u, fused._P, fused._I, z, dx) == 1
    counts = []
    _nrt_python.memsys_enable_stats()       # numba's allocation counters
    try:
        for m in (n, 2 * n):
            before = rtsys.get_allocation_stats().alloc
            assert calls(rhs, m, x, u, fused._P, fused._I, z, dx) == m
            counts.append(rtsys.get_allocation_stats().alloc - before)
    finally:
        _nrt_python.memsys_disable_stats()
    # (the arguments passed from Python count once per loop: the
    # difference of a loop of 2n calls and one of n is n calls)
    return (counts[1] - counts[0]) / n, dx


def test_the_compiled_right_hand_side_allocates_nothing(ahv):
    """Every iictrl kernel writes into the buffer it is given (``out``)
    and the gathers, regressors and the law's intermediate values live in
    the scratch part of the signal vector: a call allocates nothing (each
    allocation cost about 30 ns), and its derivative is the numpy path's."""
    s, loops, x0 = ahv
    cases = [(mds_closed_loop("sigma", MDSSettings()), None, [1.0, 0.3])]
    cases += [(loops[("sigma", plant)], x0[("sigma", plant)], None)
              for plant in ("flexible", "rigid")]
    for sys_, x, u in cases:
        fused = compile_system(sys_, backend="numba")
        x = iictrl.initial_state(sys_) if x is None else x
        u = np.ones(fused.ninputs) * s.V0 if u is None else u
        per_call, dx = _allocations_per_call(fused, x, u)
        assert per_call == 0, (sys_.name, per_call)
        ref = compile_system(sys_)._rhs(0.3, np.asarray(x, float),
                                        np.asarray(u, float))
        np.testing.assert_allclose(dx, ref, rtol=1e-12, atol=1e-12)


def _lockstep_pair(cs, T, U, X0, **kw):
    """The same batch case by case and in lockstep."""
    return [iictrl.simulate_batch(cs, T, U, X0, lockstep=ls, **kw)
            for ls in (False, True)]


def _assert_same_batches(a, b):
    assert a.status == b.status
    np.testing.assert_array_equal(a.failed_at, b.failed_at)
    np.testing.assert_array_equal(a.outputs, b.outputs)
    np.testing.assert_array_equal(a.states, b.states)
    for ea, eb in zip(a.errors, b.errors):
        assert type(ea) is type(eb)
        if ea is not None:
            assert (ea.t, ea.block, ea.signal, str(ea)) == \
                (eb.t, eb.block, eb.signal, str(eb))


def test_a_lockstep_batch_is_its_cases_run_one_by_one():
    """simulate_batch(lockstep=True) (iictrl.backends.integrators.
    rk4_lockstep: every stage of a slice's cases in one call, the cases on
    the last axis of every array) gives each case the numbers of the case
    by case path, bit for bit: per-case noise and initial states, slices
    on two threads, and a case whose disturbance overflows the plant at
    0.25 s stops alone, at the same time, with the same error."""
    from iictrl.studies.mds import mds_noise
    sys = mds_closed_loop("sigma")
    cs = compile_system(sys, backend="numba")
    T, _ = mds_noise(0, horizon=0.6)
    n = 6
    noise = np.array([mds_noise(k, horizon=0.6)[1] for k in range(n)])
    noise[2, T >= 0.25] = 1e308           # case 2: Δ/m overflows
    X0 = np.repeat(iictrl.initial_state(sys)[None], n, axis=0)
    X0[:, 0] += np.linspace(-0.1, 0.1, n)
    U = {"r": 1.0, "Delta": noise}
    for threads in (1, 2):
        a, b = _lockstep_pair(cs, T, U, X0, dt=2.5e-4, threads=threads)
        _assert_same_batches(a, b)
        assert a.status.count("failed") == 1 and a.status[2] == "failed"
        assert 0.25 <= b.failed_at[2] < 0.251
        assert np.isnan(b.outputs[2][:, T > 0.251]).all()
        assert not np.isnan(b.outputs[[0, 1, 3, 4, 5]]).any()
    # parameters the lockstep form reads once for all cases (a linear
    # block's matrices) must not differ between cases; a plant's named
    # parameters may
    Pm = np.repeat(cs._P[None], 3, axis=0)
    p0, p1 = cs._block_params["prefilter"][:2]
    Pm[1, p1 - 1] += 1.0
    assert "block(s) ['prefilter'] differ between cases" in \
        cs._lockstep_refusal(Pm)
    Pm = np.repeat(cs._P[None], 3, axis=0)
    p0, p1 = cs._block_params["mds"][:2]
    Pm[1, p0] *= 2.0
    assert cs._lockstep_refusal(Pm) is None
    # the default takes the lockstep path from LOCKSTEP_MIN_CASES cases a
    # thread, and gives the same numbers
    from iictrl.backends.fused import LOCKSTEP_MIN_CASES
    m = LOCKSTEP_MIN_CASES
    big = {"r": 1.0, "Delta": np.resize(noise[[0, 1, 3]], (m, len(T)))}
    X0m = np.resize(X0, (m, X0.shape[1]))
    a, b = _lockstep_pair(cs, T, big, X0m, threads=1)
    _assert_same_batches(iictrl.simulate_batch(cs, T, big, X0m, threads=1),
                         b)
    _assert_same_batches(a, b)


def _one_case_update(t, x, u, p):
    """A user's plant written for one case (np.array of scalars)."""
    return np.array([x[1], -p.k * x[0] - 0.4 * x[1] + u[0]])


def _branching_update(t, x, u, p):
    """The same plant with a branch on a state (not traceable)."""
    k = p.k if x[0] < 1e9 else 0.0
    return np.array([x[1], -k * x[0] - 0.4 * x[1] + u[0]])


def _user_plant_loop(update):
    """A user's two-state plant (states q, w; input f; parameter k = 2)
    of kernel `update`, on the numba backend."""
    plant = iictrl.fast_nlsys(update, None, states=["q", "w"],
                              inputs=["f"], name="user_plant",
                              params={"k": 2.0})
    return compile_system(ct.interconnect([plant], inputs=["f"],
                                          outputs=["q", "w"]),
                          backend="numba")


def test_lockstep_is_refused_for_kernels_written_per_case(caplog):
    """A user's kernel that builds its result with np.array([...]) of
    scalars and branches on a state (so it is compiled as written, not
    traced) compiles for one case only: lockstep=True says so, the
    default runs the cases one by one (and logs why), and the numbers
    are those of lockstep=False."""
    import logging

    cs = _user_plant_loop(_branching_update)
    n = 32
    T = np.linspace(0, 1, 11)
    X0 = np.column_stack([np.linspace(-1, 1, n), np.zeros(n)])
    with pytest.raises(ValueError, match="lockstep=True.*do not compile "
                                         "for rows over cases"):
        iictrl.simulate_batch(cs, T, 0.5, X0, lockstep=True, threads=1)
    with caplog.at_level(logging.INFO, logger="iictrl"):
        a = iictrl.simulate_batch(cs, T, 0.5, X0, threads=1)
    assert "runs case by case" in caplog.text
    b = iictrl.simulate_batch(cs, T, 0.5, X0, lockstep=False, threads=1)
    _assert_same_batches(a, b)
    with pytest.raises(ValueError, match="lockstep must be None, True or "
                                         "False"):
        iictrl.simulate_batch(cs, T, 0.5, X0, lockstep="yes")


def test_a_kernel_written_per_case_is_traced_and_runs_in_lockstep():
    """np.array([...]) of scalars compiles for one case only, but traced
    (iictrl.backends.trace) the kernel is straight-line code over one
    case's values: the lockstep batch runs it, with the numbers of the
    cases run one by one."""
    cs = _user_plant_loop(_one_case_update)
    X0 = np.column_stack([np.linspace(-1, 1, 32), np.zeros(32)])
    a, b = _lockstep_pair(cs, np.linspace(0, 1, 11), 0.5, X0, threads=1)
    _assert_same_batches(a, b)
    assert np.all(np.isfinite(a.outputs)) and a.status == ["ok"] * 32


def test_the_first_lockstep_batch_may_have_per_case_parameters():
    """The lockstep module is generated at the first lockstep batch, from
    the parameters the loop was built with, not from the batch's per-case
    values (which no single kernel vector holds)."""
    cs = _user_plant_loop(_one_case_update)
    X0 = np.column_stack([np.ones(20), np.zeros(20)])
    k = np.linspace(1.0, 3.0, 20)
    a, b = _lockstep_pair(cs, np.linspace(0, 1, 11), 0.5, X0, threads=1,
                          params={"user_plant": {"k": k}})
    _assert_same_batches(a, b)
    # each case its own k: the cases differ
    assert len({float(v) for v in b.outputs[:, 0, -1]}) == 20


def test_a_thread_runs_its_lockstep_cases_in_slices(monkeypatch):
    """More cases a thread than LOCKSTEP_MAX_CASES: lockstep slices of at
    most that many, in turn (the working set stays in the cache), through
    a lockstep function generated for slices of exactly that width (the
    shorter slices padded), with the numbers of the cases run one by
    one."""
    from iictrl.backends import fused, integrators
    loop = mds_law_loop("ii-sigma")
    cs = compile_system(loop, backend="numba")
    T = np.linspace(0, 2, 21)
    X0 = np.repeat(iictrl.initial_state(loop)[None, :], 40, axis=0)
    X0[:, 0] += np.linspace(-0.2, 0.2, 40)
    slices = []
    real = integrators.rk4_lockstep

    def recorded(rhs, nz, width, c0, c1, *args):
        slices.append((width, c0, c1))
        return real(rhs, nz, width, c0, c1, *args)
    monkeypatch.setattr(fused, "LOCKSTEP_MAX_CASES", 16)
    monkeypatch.setattr(integrators, "rk4_lockstep", recorded)
    kw = dict(dt=0.01, threads=1)
    b = iictrl.simulate_batch(cs, T, 0.0, X0, lockstep=True, **kw)
    assert slices == [(16, 0, 13), (16, 13, 27), (16, 27, 40)]
    # fewer cases than the limit: the function of the next power of two
    # from 8 (padded), compiled for that width at its first use
    monkeypatch.setattr(fused, "LOCKSTEP_MAX_CASES", 64)
    assert [fused._slice_width(k) for k in (1, 8, 9, 20, 33, 64, 65)] == \
        [8, 8, 16, 32, 64, 64, 64]
    slices.clear()
    c = iictrl.simulate_batch(cs, T, 0.0, X0[:20], lockstep=True, **kw)
    assert slices == [(32, 0, 20)] and set(cs._lockstep) == {16, 32}
    _assert_same_batches(c, iictrl.simulate_batch(cs, T, 0.0, X0[:20],
                                                  lockstep=False, **kw))
    assert b.status == ["ok"] * 40
    a = iictrl.simulate_batch(cs, T, 0.0, X0, lockstep=False, **kw)
    _assert_same_batches(a, b)


def _called_kernels(cs):
    """The kernels the generated functions (one case, and the lockstep
    batch's) still call, by qualified name (the rest are traced into
    straight-line code)."""
    import re
    from iictrl.backends.fused import _generate_batch
    with open(cs.source_path) as fh:
        texts = [fh.read(), _generate_batch(cs, cs._src, cs._params)[0]]
    called = set()
    for text in texts:
        names = dict(re.findall(r"^# (_b?k\d+) = (\S+) ", text, re.M))
        body = text[text.index("\n@_jit"):]
        called |= {names[a] for a in re.findall(r"\b(_b?k\d+)\(", body)}
    return called


def test_every_kernel_of_every_law_is_traced_but_the_guard():
    guard = {"iictrl.backends.kernels.all_finite",
             "iictrl.backends.kernels.finite_columns"}
    for name in LAWS:
        cs = compile_system(mds_law_loop(name), backend="numba")
        assert _called_kernels(cs) == guard, name


def test_a_kernel_that_branches_on_a_state_is_called():
    called = _called_kernels(_user_plant_loop(_branching_update))
    assert any(name.endswith("update") for name in called)


@pytest.mark.slow
def test_an_ahv_lockstep_batch_is_its_cases_run_one_by_one(ahv):
    """The AHV campaign's batch (per-case ΔC draws of ±40 %, read per case
    from the lockstep call's parameter rows; one case loses the vehicle
    at 2.55 s) in lockstep and case by case: the same numbers, bit for
    bit, and the same failure."""
    from iictrl.studies.campaign import _RECORDED
    sys, T, U, X0, params = _ahv_draws(ahv)
    cs = compile_system(sys, backend="numba")
    a, b = _lockstep_pair(cs, T, U, X0, dt=0.01, outputs=_RECORDED,
                          params=params, threads=1)
    assert "failed" in a.status
    _assert_same_batches(a, b)
