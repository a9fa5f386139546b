"""The compiled and batched simulation path (issue 6)."""

import importlib.util
import warnings

import numpy as np
import pytest
import control as ct

import iictrl
from iictrl.backends.compiled import compile_system, simulate_batch
from iictrl.studies import ahv as study
from iictrl.studies.mds import MDSSettings, mds_closed_loop, mds_noise


def _rel_err(a, b):
    rng = np.ptp(b, axis=-1, keepdims=True)
    rng = np.where(rng > 0, rng, 1.0)
    return float(np.max(np.abs(a - b) / rng))


@pytest.fixture(scope="module")
def ahv_loop():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        s = study.AHVSettings()
        sys = study.ahv_closed_loop("sigma", s)
        x0, _ = study.ahv_initial_state(sys, s)
    return s, sys, x0


def test_every_iictrl_block_is_batch_capable(ahv_loop):
    _, sys, _ = ahv_loop
    for loop in (sys, mds_closed_loop("sigma")):
        cs = compile_system(loop)
        assert cs.safe_blocks == []
        assert len(cs.batch_blocks) == len(loop.syslist)


@pytest.mark.parametrize("which", ["ahv", "mds"])
def test_compiled_dynamics_equal_the_interconnection(ahv_loop, rng, which):
    """Batch evaluation (the vectorized controller, plants and filters) =
    column-by-column = python-control's system, at random points."""
    if which == "ahv":
        s, sys, x0 = ahv_loop
        U = np.array([s.V0 + 50, s.h0 + 500, 0.1, -0.2])[:, None] \
            * np.ones(6)
    else:
        sys = mds_closed_loop("sigma")
        x0 = iictrl.initial_state(sys) + 0.3
        U = np.array([1.0, 0.7])[:, None] * np.ones(6)
    cs = compile_system(sys)
    X = x0[:, None] * (1 + 1e-2 * rng.standard_normal((x0.size, 6)))
    D = cs.dynamics(0.0, X, U)
    Y = cs.output(0.0, X, U)
    for k in range(6):
        np.testing.assert_allclose(D[:, k], sys.dynamics(0.0, X[:, k],
                                                         U[:, k]),
                                   rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(Y[:, k], sys.output(0.0, X[:, k],
                                                       U[:, k]),
                                   rtol=1e-13, atol=1e-13)
        np.testing.assert_array_equal(cs.dynamics(0.0, X[:, k], U[:, k]),
                                      cs._rhs(0.0, X[:, k], U[:, k]))


BACKENDS = ["numpy", pytest.param("numba", marks=pytest.mark.skipif(
    importlib.util.find_spec("numba") is None, reason="needs numba"))]


@pytest.mark.slow
@pytest.mark.parametrize("backend", BACKENDS)
def test_compiled_fig2_equals_input_output_response(backend):
    s = MDSSettings()
    sys = mds_closed_loop("sigma", s)
    T = np.linspace(0, 30, 3001)
    U = np.vstack([np.full_like(T, s.reference), 0 * T])
    x0 = iictrl.initial_state(sys)
    ref = ct.input_output_response(sys, T, U, x0, solve_ivp_kwargs=dict(
        rtol=1e-10, atol=1e-12))
    fast = iictrl.simulate(compile_system(sys, backend=backend), T, U, x0,
                           rtol=1e-10, atol=1e-12)
    assert fast.output_labels == ref.output_labels
    assert _rel_err(fast.outputs, ref.outputs) < 1e-6
    assert _rel_err(fast.states, ref.states) < 1e-6


@pytest.mark.slow
@pytest.mark.parametrize("backend", BACKENDS)
def test_compiled_fig5_equals_input_output_response(ahv_loop, backend):
    """The first 20 s of the Fig. 5 manoeuvre (the climb starts there)."""
    s, sys, x0 = ahv_loop
    T = np.arange(0, 20 + 1e-9, 0.05)
    U = {"V_r": s.V0 + s.dV, "h_r": s.h0 + s.dh}
    Uarr = iictrl.simulation.input_array(sys, T, U)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = ct.input_output_response(sys, T, Uarr, x0, solve_ivp_kwargs=dict(
            rtol=1e-9, atol=1e-11))
    fast = iictrl.simulate(compile_system(sys, backend=backend), T, U, x0,
                           rtol=1e-9, atol=1e-11)
    assert _rel_err(fast.outputs, ref.outputs) < 1e-6


@pytest.mark.slow
def test_a_batch_equals_its_cases_run_alone():
    """N noise realizations together give the single runs' trajectories."""
    s = MDSSettings()
    cs = compile_system(mds_closed_loop("sigma", s))
    T, D0 = mds_noise(0, s, horizon=0.5)
    noise = np.array([mds_noise(k, s, horizon=0.5)[1] for k in range(4)])
    res = simulate_batch(cs, T, {"r": s.reference, "Delta": noise},
                         dt=2.5e-4)
    assert res.status == ["ok"] * 4
    for k in range(4):
        one = simulate_batch(cs, T, {"r": s.reference, "Delta": noise[k]},
                             dt=2.5e-4)
        np.testing.assert_allclose(res.outputs[k], one.outputs[0],
                                   rtol=1e-12, atol=1e-12)
    # and the RK4 trajectory converges to the adaptive solver's
    ref = iictrl.simulate(cs, T, {"r": s.reference, "Delta": noise[1]},
                          hold="zoh")
    assert _rel_err(res.outputs[1], ref.outputs) < 1e-5
    r1 = res.response(1)
    assert r1.output_labels == ref.output_labels


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_inputs_the_cases_share_are_held_once(backend):
    """Inputs given once for every case (scalars, or one time series) are
    one row, seen by every case (a read-only view in the result): the
    numbers of the same inputs given per case, bit for bit, in lockstep
    and case by case."""
    if backend == "numba":
        pytest.importorskip("numba")
    s = MDSSettings()
    cs = compile_system(mds_closed_loop("sigma", s), backend=backend)
    T, D = mds_noise(0, s, horizon=0.3)
    X0 = np.repeat(iictrl.initial_state(cs.system)[None], 20, axis=0)
    X0[:, 0] += np.linspace(-0.1, 0.1, 20)
    shared = {"r": s.reference, "Delta": D}
    per = {"r": np.full((20, len(T)), s.reference),
           "Delta": np.repeat(D[None], 20, axis=0)}
    for kw in ([{}] if backend == "numpy" else
               [{"lockstep": True}, {"lockstep": False}]):
        a = simulate_batch(cs, T, shared, X0, dt=2.5e-4, **kw)
        b = simulate_batch(cs, T, per, X0, dt=2.5e-4, **kw)
        assert a.inputs.shape == b.inputs.shape == (20, 2, len(T))
        assert a.inputs.strides[0] == 0 and not a.inputs.flags.writeable
        np.testing.assert_array_equal(a.inputs, b.inputs)
        np.testing.assert_array_equal(a.outputs, b.outputs)
        np.testing.assert_array_equal(a.states, b.states)
        assert a.status == b.status == ["ok"] * 20


def test_per_case_ahv_parameters_equal_scalar_runs(ahv_loop):
    """ΔC drawn per case (batched AHVParameters) = each case with its own
    scalar parameters."""
    s, sys, x0 = ahv_loop
    cs = compile_system(sys)
    nominal = sys.syslist[-1].params["ahv"]
    draws = [{"L": -0.2}, {"CM_de": 0.3, "D": 0.1}, {}]
    T = np.arange(0, 2 + 1e-9, 0.05)
    U = {"V_r": s.V0 + s.dV, "h_r": s.h0 + s.dh}
    res = simulate_batch(cs, T, U, x0, n=3, dt=0.01, params={
        "ahv": {"ahv": nominal.with_uncertainty_batch(draws)}})
    assert res.status == ["ok"] * 3
    batch = nominal.with_uncertainty_batch(draws)
    for k, d in enumerate(draws):
        # the case alone, its draw sliced from the batch: the batch's
        # arithmetic, to 1e-12
        alone = simulate_batch(cs, T, U, x0, dt=0.01, params={
            "ahv": {"ahv": batch.take_cases([k])}})
        np.testing.assert_allclose(res.outputs[k], alone.outputs[0],
                                   rtol=1e-12, atol=1e-12)
        # with scalar parameters: numpy's vectorized sin/exp may differ
        # from the scalar ones in the last bit, so 1e-10
        one = simulate_batch(cs, T, U, x0, dt=0.01, params={
            "ahv": {"ahv": nominal.with_uncertainty(d)}})
        np.testing.assert_allclose(res.outputs[k], one.outputs[0],
                                   rtol=1e-10, atol=1e-10)
    assert _rel_err(res.outputs[0], res.outputs[1]) > 1e-4


def test_a_failing_case_stops_alone_and_keeps_its_trajectory():
    """Case 1 starts with ĝ_2 = θ̂(1/m) below the guard: it fails at
    t = 0 with the guard's error; the others run to the end."""
    s = MDSSettings()
    sys = mds_closed_loop("sigma", s)
    x0 = iictrl.initial_state(sys)
    X0 = np.repeat(x0[None, :], 3, axis=0)
    j = sys.state_labels.index("ctrl_thetahat_inv_m")
    X0[1, j] = 0.0
    T = np.linspace(0, 0.2, 21)
    res = simulate_batch(sys, T, {"r": 1.0}, X0, dt=1e-3)
    assert res.status == ["ok", "failed", "ok"]
    assert isinstance(res.errors[1], iictrl.VanishingEffectivenessError)
    assert res.failed_at[1] == 0.0
    assert np.isfinite(res.outputs[[0, 2]]).all()
    assert res.response(1).time.size == 1
    sub = simulate_batch(sys, T, {"r": 1.0}, X0, dt=1e-3,
                         outputs=["x1", "u_c"], record_states=False)
    assert sub.outputs.shape == (3, 2, len(T))
    np.testing.assert_array_equal(sub.outputs[0],
                                  res.outputs[0][[sys.output_labels.index(
                                      "x1"), sys.output_labels.index(
                                          "u_c")]])
    assert sub.response(0).output_labels == ["x1", "u_c"]
    with pytest.raises(ValueError, match="outputs: unknown signal"):
        simulate_batch(sys, T, {"r": 1.0}, outputs=["nope"])
    with pytest.raises(ValueError, match=r"U\['r'\] must be a scalar"):
        simulate_batch(sys, T, {"r": np.ones((2, 5))})
    with pytest.raises(ValueError, match="X0 must have shape"):
        simulate_batch(sys, T, {"r": 1.0}, np.zeros((3, 2)))
    with pytest.raises(ValueError, match="dt must be > 0"):
        simulate_batch(sys, T, {"r": 1.0}, dt=0.0)
    with pytest.raises(TypeError, match="nonlinear InterconnectedSystem"):
        compile_system(iictrl.mds_plant())


def _gain(t, x, u, p):
    return p.k * u


def _lag(t, x, u, p):
    return (u[0] + u[1] - x) / p.tau


def test_outputs_that_read_block_inputs_come_in_the_subsystems_order():
    """A loop whose evaluation order (the lag, without feedthrough, first)
    is not the order of its subsystems, with system outputs that read block
    inputs: every path gives python-control's outputs, one case and a
    batch (the compiled paths once concatenated the block inputs in
    evaluation order)."""
    gain = iictrl.fast_nlsys(None, _gain, inputs=["a_in"], outputs=["a_out"],
                             params={"k": 2.0}, name="A")
    lag = iictrl.fast_nlsys(_lag, None, states=["xb"],
                            inputs=["b_in", "b_ref"], params={"tau": 0.5},
                            name="B")
    sys_ = ct.interconnect(
        [gain, lag], connections=[["A.a_in", "B.xb"], ["B.b_in", "-A.a_out"]],
        inplist=["B.b_ref"], inputs=["r"],
        outlist=["A.a_in", "B.b_in", "B.b_ref", "A.a_out"],
        outputs=["a_in", "b_in", "b_ref", "a_out"])
    x, u = np.array([0.7]), np.array([0.3])
    want = sys_.output(0.0, x, u)
    np.testing.assert_array_equal(want, [0.7, -1.4, 0.3, 1.4])
    T = np.linspace(0, 2, 21)
    ref = iictrl.simulate(sys_, T, {"r": 1.0}, [0.7])
    backends = ["numpy"] + (["numba"] if importlib.util.find_spec("numba")
                            else [])
    for backend in backends:
        cs = compile_system(sys_, backend=backend)
        assert [b.name for b in cs.blocks] == ["B", "A"]
        np.testing.assert_array_equal(cs.output(0.0, x, u), want)
        np.testing.assert_array_equal(
            cs.output(0.0, x[:, None], u[:, None])[:, 0], want)
        resp = iictrl.simulate(cs, T, {"r": 1.0}, [0.7])
        np.testing.assert_allclose(resp.outputs, ref.outputs, rtol=1e-6,
                                   atol=1e-9)
        batch = simulate_batch(cs, T, {"r": 1.0}, X0=np.array([[0.7], [0.7]]),
                               dt=0.01)
        np.testing.assert_allclose(batch.outputs[0], ref.outputs, rtol=1e-6,
                                   atol=1e-6)


def test_compile_system_auto_picks_numba_else_numpy_and_says_why(
        monkeypatch, caplog):
    """compile_system(loop, backend='auto') was refused although the
    CLI, the studies and the notebooks take 'auto' (issue 34)."""
    import logging
    from iictrl.backends import compiled
    from iictrl.backends.core import CompiledSystem
    from iictrl.studies.mds import mds_closed_loop
    loop = mds_closed_loop("sigma")
    caplog.set_level(logging.INFO, logger="iictrl")
    if compiled.numba_available():
        from iictrl.backends.fused import FusedSystem
        assert isinstance(compile_system(loop, backend="auto"), FusedSystem)
    # a block without a numba kernel: numpy, and the log says which
    lag = ct.nlsys(lambda t, x, u, p: -x + u, None, inputs=["r"],
                   states=["y"], outputs=["y"], name="plain")
    plain = iictrl.closed_loop([lag], inputs=["r"])
    got = compile_system(plain, backend="auto")
    assert type(got) is CompiledSystem
    if compiled.numba_available():
        assert "backend='auto'" in caplog.text and "plain" in caplog.text
    monkeypatch.setattr(compiled, "numba_available", lambda: False)
    caplog.clear()
    assert type(compile_system(loop, backend="auto")) is CompiledSystem
    assert "numba is not installed" in caplog.text
    with pytest.raises(ValueError, match="ahead_of_time=True needs "
                                         "backend='numba'"):
        compile_system(loop, backend="auto", ahead_of_time=True)
    with pytest.raises(ValueError, match="'numpy', 'numba' or 'auto'"):
        compile_system(loop, backend="jax")
