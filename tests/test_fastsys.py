"""A user's own plant and controller, with public names only, on every
backend (iictrl.fast_nlsys, iictrl.regressor).

The plant is not one of the paper's: a velocity-like loop
v̇ = −0.3 + a·v|v| + b·(2 + cos v)·u, with a and b unknown to the
controller, plus a first-order actuator of the user's. Each equation is
written once, as a kernel function; the python-control block, the numpy
compiled path, the batches and the numba backend all come from it.
"""

import warnings

import numpy as np
import pytest
import control as ct

import iictrl
from iictrl import StepGains, StrictFeedbackModel, StrictFeedbackStep

TRUE = {"a": -0.2, "b": 1.5}


def velocity_update(t, x, u, p):
    """v̇ [m/s²] from v [m/s] and the actuator force u [-]."""
    v = x[0]
    return np.array([-0.3 + p.a * v * abs(v) + p.b * (2 + np.cos(v)) * u[0]])


def actuator_update(t, x, u, p):
    """First-order lag, time constant p.tau [s]."""
    return np.array([(u[0] - x[0]) / p.tau])


def phi1(s, p):
    return np.array([s[0] * abs(s[0])])


def phi2(s, p):
    return np.array([2 + np.cos(s[0])])


def drift(s, p):
    return p.d0


def _loop(tau=0.02, plant_params=None):
    plant = iictrl.fast_nlsys(velocity_update, None, states=["v"],
                              inputs=["u"], name="vel",
                              params=plant_params or TRUE)
    actuator = iictrl.fast_nlsys(actuator_update, None, states=["u_act"],
                                 inputs=["u_c"], name="act",
                                 params={"tau": tau})
    model = StrictFeedbackModel(steps=[StrictFeedbackStep(
        "v", theta1=("a",), phi1=iictrl.regressor(phi1, ["v"]),
        theta2=("b",), phi2=iictrl.regressor(phi2, ["v"]),
        drift=iictrl.regressor(drift, ["v"], params={"d0": -0.3}))],
        input="u")
    ctrl = iictrl.ii_controller(model, [StepGains(
        k=2.0, r=[1.0, 0.5], sigma=0.01, theta_c=[-0.1, 1.0],
        theta_hat0=[-0.1, 1.0])], reference=("v_d", "v_d_dot"))
    return iictrl.closed_loop(
        [iictrl.reference_prefilter(1.0, outputs=["v_d", "v_d_dot"]), ctrl,
         iictrl.command_filter("u_cd", 50, 1, -2.0, 2.0, 20.0), actuator,
         plant],
        aliases={"vel.u": "u_act"}, inputs=["r"])


def _rel(a, b):
    rng = np.ptp(b, axis=1)[:, None]
    return float(np.max(np.abs(a - b) / np.where(rng > 0, rng, 1.0)))


def test_the_python_control_block_is_the_equation():
    plant = iictrl.fast_nlsys(velocity_update, None, states=["v"],
                              inputs=["u"], name="vel", params=TRUE)
    assert isinstance(plant, ct.NonlinearIOSystem)
    v, u = -1.3, 0.4
    expect = -0.3 + TRUE["a"] * v * abs(v) + TRUE["b"] * (2 + np.cos(v)) * u
    assert plant.dynamics(0.0, [v], [u]) == pytest.approx([expect], 1e-15)
    # run-time parameters, python-control's way
    assert plant.dynamics(0.0, [v], [u], params={"a": 0.0}) == \
        pytest.approx([-0.3 + TRUE["b"] * (2 + np.cos(v)) * u], 1e-15)
    np.testing.assert_array_equal(plant.output(0.0, [v], [u]), [v])
    lin = ct.linearize(plant, [1.0], [0.5])
    assert lin.A[0, 0] == pytest.approx(
        2 * TRUE["a"] - TRUE["b"] * np.sin(1.0) * 0.5, rel=1e-6)


@pytest.fixture(scope="module")
def runs():
    loop = _loop()
    T = np.linspace(0, 10, 201)
    ref = iictrl.simulate(loop, T, {"r": 1.5})
    return loop, T, ref


def test_the_loop_tracks(runs):
    loop, T, ref = runs
    assert ref.outputs["v"][-1] == pytest.approx(1.5, abs=1e-2)
    assert np.abs(ref.outputs["u_c"]).max() <= 2.0 * (1 + 1e-9)


def test_the_numpy_compiled_path_takes_the_same_steps(runs):
    loop, T, ref = runs
    fast = iictrl.compile_system(loop)
    assert fast.safe_blocks == []          # batch-capable without set_batch
    resp = iictrl.simulate(fast, T, {"r": 1.5})
    assert _rel(resp.states, ref.states) < 1e-12


def test_the_numba_backend_runs_the_same_equations(runs):
    pytest.importorskip("numba")
    loop, T, ref = runs
    fused = iictrl.compile_system(loop, backend="numba")
    x0 = iictrl.initial_state(loop)
    u = np.array([1.5])
    slow = iictrl.compile_system(loop)
    for x in (x0, ref.states[:, 40], ref.states[:, -1]):
        np.testing.assert_allclose(fused.dynamics(0.3, x, u),
                                   slow.dynamics(0.3, x, u), rtol=1e-12,
                                   atol=1e-12)
    resp = iictrl.simulate(fused, T, {"r": 1.5})
    # the compiled integrator: the same method and tolerances; the
    # filters' rate limit makes step choices sensitive to rounding
    assert _rel(resp.states, ref.states) < 1e-6


def test_batches_of_the_users_blocks(runs):
    """Per-case plant parameters: each case of the batch equals the same
    case run alone (a batch of one), to the bit."""
    loop, T, _ = runs
    a = np.array([-0.1, -0.2, -0.3, -0.25])
    batch = iictrl.simulate_batch(loop, T, {"r": 1.5}, n=4,
                                  params={"vel": {"a": a}}, dt=0.005)
    assert batch.status == ["ok"] * 4
    for k in (0, 3):
        one = iictrl.simulate_batch(loop, T, {"r": 1.5},
                                    params={"vel": {"a": a[k]}}, dt=0.005)
        np.testing.assert_array_equal(batch.states[k], one.states[0])
    v = batch.outputs[:, batch.output_labels.index("v"), 50]
    assert np.ptp(v) > 1e-4                               # the cases differ


def test_a_kernel_numba_cannot_compile_is_named():
    pytest.importorskip("numba")

    def bad_update(t, x, u, p):
        # a branch on a state (not traceable: compiled by numba) around
        # an object numba cannot type
        if x[0] > 0.0:
            return np.array([x[0] * float(object() is not None)])
        return np.array([x[0]])
    plant = iictrl.fast_nlsys(bad_update, None, states=["v"], inputs=["u"],
                              name="bad", params={"k": 1.0})
    loop = ct.interconnect([plant], inputs=["u"], outputs=["v"])
    with pytest.raises(ValueError, match=r"block 'bad' update: numba "
                       r"cannot compile .*bad_update"):
        iictrl.compile_system(loop, backend="numba")
    # every other path still runs the function
    resp = iictrl.simulate(iictrl.compile_system(loop), [0, 1], {"u": 0.0},
                           [1.0])
    assert resp.states[0, -1] == pytest.approx(np.e, rel=1e-6)


def test_feedthrough_is_read_from_the_output_function():
    def reads_u(t, x, u, p):
        return np.array([x[0] + u[0]])

    def ignores_u(t, x, u, p):
        return np.array([2 * x[0]])
    from iictrl.backends.ordered import has_feedthrough
    kw = dict(states=["v"], inputs=["u"], outputs=["y"])
    assert has_feedthrough(iictrl.fast_nlsys(actuator_update, reads_u,
                                             params={"tau": 1.0}, **kw))
    assert not has_feedthrough(iictrl.fast_nlsys(
        actuator_update, ignores_u, params={"tau": 1.0}, **kw))
    assert not has_feedthrough(iictrl.fast_nlsys(
        actuator_update, reads_u, params={"tau": 1.0}, feedthrough=False,
        **kw))


def test_bad_parameters_are_refused_by_name():
    kw = dict(states=["v"], inputs=["u"], name="vel")
    with pytest.raises(ValueError, match="'_a' must be a Python identifier"):
        iictrl.fast_nlsys(velocity_update, None, params={"_a": 1.0}, **kw)
    with pytest.raises(ValueError, match=r"params\['a'\] must not contain "
                       r"NaN"):
        iictrl.fast_nlsys(velocity_update, None,
                          params={"a": np.nan, "b": 1.0}, **kw)
    with pytest.raises(TypeError, match=r"params\['a'\] must be a real"):
        iictrl.fast_nlsys(velocity_update, None,
                          params={"a": "x", "b": 1.0}, **kw)
    with pytest.raises(ValueError, match="outputs are the states"):
        iictrl.fast_nlsys(velocity_update, None, outputs=["y", "z"],
                          params=TRUE, **kw)
    fast = iictrl.compile_system(_loop())
    with pytest.raises(ValueError, match="block 'vel'.*a must be finite"):
        fast.set_params({"vel": {"a": np.inf}})
    with pytest.raises(ValueError, match=r"block 'vel'.*b must have shape"):
        fast.set_params({"vel": {"b": np.ones((2, 2))}})


def test_array_parameters_reach_the_kernel():
    """A matrix parameter: p.K is a (1, 2) array in every path."""
    def update(t, x, u, p):
        return np.array([x[1], -(p.K[0, 0] * x[0] + p.K[0, 1] * x[1])
                         + u[0]])
    K = np.array([[4.0, 0.5]])
    sys = iictrl.fast_nlsys(update, None, states=["x", "v"], inputs=["u"],
                            name="osc", params={"K": K})
    x, u = np.array([0.3, -0.2]), np.array([0.1])
    expect = [x[1], -(K @ x)[0] + u[0]]
    np.testing.assert_allclose(sys.dynamics(0.0, x, u), expect, rtol=1e-15)
    loop = ct.interconnect([sys], inputs=["u"], outputs=["x", "v"])
    pytest.importorskip("numba")
    fused = iictrl.compile_system(loop, backend="numba")
    np.testing.assert_allclose(fused.dynamics(0.0, x, u), expect,
                               rtol=1e-15)


def test_a_changed_kernel_is_a_new_generated_source(tmp_path):
    """Two kernels of the same name and different bodies give different
    generated sources (numba's cache is keyed by the source file, so it
    can never serve the old code for the new kernel)."""
    pytest.importorskip("numba")
    from iictrl.backends.fused import _fingerprint
    ns1, ns2 = {"np": np}, {"np": np}
    exec("def f(t, x, u, p):\n    return np.array([-x[0]])\n", ns1)
    exec("def f(t, x, u, p):\n    return np.array([-2 * x[0]])\n", ns2)
    assert _fingerprint(ns1["f"]) != _fingerprint(ns2["f"])
    texts = []
    for ns in (ns1, ns2):
        sys = iictrl.fast_nlsys(ns["f"], None, states=["x"], inputs=["u"],
                                name="decay")
        loop = ct.interconnect([sys], inputs=["u"], outputs=["x"])
        fused = iictrl.compile_system(loop, backend="numba")
        texts.append(fused._module.__name__)
        assert fused.dynamics(0.0, [1.0], [0.0])[0] == (
            -1.0 if ns is ns1 else -2.0)
    assert texts[0] != texts[1]


def test_a_batch_with_a_plain_block_says_it_runs_case_by_case():
    def plain(t, x, u, params):
        return -params["k"] * x
    slow = ct.nlsys(plain, None, states=["x"], inputs=["u"], outputs=["x"],
                    params={"k": 1.0}, name="plain")
    loop = ct.interconnect([slow], inputs=["u"], outputs=["x"])
    with pytest.warns(iictrl.SlowPathWarning, match=r"\['plain'\].*"
                      r"fast_nlsys"):
        iictrl.simulate_batch(loop, [0.0, 0.1], {"u": 0.0}, X0=[1.0])
    fast = iictrl.fast_nlsys(lambda t, x, u, p: -p.k * x, None,
                             states=["x"], inputs=["u"], name="fast",
                             params={"k": 1.0})
    loop = ct.interconnect([fast], inputs=["u"], outputs=["x"])
    with warnings.catch_warnings():
        warnings.simplefilter("error", iictrl.SlowPathWarning)
        out = iictrl.simulate_batch(loop, [0.0, 0.1], {"u": 0.0}, X0=[1.0],
                                    dt=0.001)
    assert out.states[0, 0, -1] == pytest.approx(np.exp(-0.1), rel=1e-10)


def _drive(t, x, u, p):
    return np.array([0.4 + 0.0 * u[0]])


def _drag(v, a):
    """A helper the user's kernel calls: a·v|v| (plain Python)."""
    return a * v * abs(v)


def velocity_update_with_helper(t, x, u, p):
    v = x[0]
    return np.array([-0.3 + _drag(v, p.a) + p.b * (2 + np.cos(v)) * u[0]])


def test_plain_helpers_of_a_kernel_are_compiled_with_it():
    """A kernel may call plain Python functions of its own: the numba
    backend compiles them with it (numba alone would refuse a call to a
    plain function), and the result equals the numpy path."""
    pytest.importorskip("numba")
    plant = iictrl.fast_nlsys(velocity_update_with_helper, None,
                              states=["v"], inputs=["u"], name="vel",
                              params=TRUE)
    drive = iictrl.fast_nlsys(None, _drive, inputs=["r"],
                              outputs=["u"],
                              name="drive")
    loop = iictrl.closed_loop([drive, plant], inputs=["r"])
    fused = iictrl.compile_system(loop, backend="numba")
    slow = iictrl.compile_system(loop)
    for v in (-1.3, 0.2, 2.5):
        np.testing.assert_allclose(fused.dynamics(0.0, [v], [0.0]),
                                   slow.dynamics(0.0, [v], [0.0]),
                                   rtol=1e-13)
    expect = -0.3 + TRUE["a"] * 2.5 * 2.5 + TRUE["b"] * (2 + np.cos(2.5)) * 0.4
    assert fused.dynamics(0.0, [2.5], [0.0])[0] == pytest.approx(expect,
                                                                 1e-13)
