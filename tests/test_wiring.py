"""Closed-loop wiring, ordered evaluation, operating points."""

import numpy as np
import pytest
import control as ct

import iictrl
from iictrl.backends.ordered import set_feedthrough
from iictrl.studies.mds import MDSSettings, mds_closed_loop


def test_ordered_evaluation_equals_python_control_fixed_point(rng):
    """One pass in dependency order gives python-control's own result."""
    sys = mds_closed_loop("sigma")
    reference = ct.InterconnectedSystem.__new__(ct.InterconnectedSystem)
    reference.__dict__.update(sys.__dict__)
    for _ in range(10):
        x = rng.normal(size=sys.nstates) * 0.5
        x[sys.state_labels.index("ctrl_thetahat_inv_m")] = 2.0
        u = rng.normal(size=2)
        np.testing.assert_allclose(sys._rhs(0.3, x, u),
                                   reference._rhs(0.3, x, u), rtol=1e-13,
                                   atol=1e-13)
        np.testing.assert_allclose(sys._out(0.3, x, u),
                                   reference._out(0.3, x, u), rtol=1e-13,
                                   atol=1e-13)


def test_controller_is_evaluated_once_per_rhs_call():
    sys = mds_closed_loop("sigma")
    law = iictrl.controller_law(sys.syslist[1])
    calls = []
    original = law._evaluate

    def counting(t, x, u, trace=False):
        calls.append(t)
        return original(t, x, u, trace)

    law._evaluate = counting
    x0 = iictrl.initial_state(sys)
    sys._rhs(0.0, x0, np.array([1.0, 0.0]))
    # one output evaluation; the update reuses it (same inputs)
    assert len(calls) == 2
    assert law._batch_cache[0][0] == 0.0


def test_parameter_collision_is_an_error():
    a = iictrl.mds_plant(name="a")
    b = iictrl.mds_plant(name="b", inputs=("u2", "Delta2"))
    with pytest.raises(ValueError, match="both define the parameter 'm'"):
        iictrl.check_param_collisions([a, b])
    with pytest.raises(ValueError, match="both define the parameter"):
        iictrl.closed_loop([a, b])


def test_wiring_errors_name_the_signals():
    plant = iictrl.mds_plant()
    filt = iictrl.command_filter("u_cd", 10)
    with pytest.raises(ValueError, match=r"\['u_filter.u_cd'\] are driven "
                                         r"by no block output: the loop "
                                         r"would be open"):
        iictrl.closed_loop([filt, plant], aliases={"mds.u": "u_c"},
                           inputs=["Delta"])
    with pytest.raises(ValueError, match="is not an output of any block"):
        iictrl.closed_loop([filt, plant], aliases={"mds.u": "nothing"},
                           inputs=["u_cd", "Delta"])
    other = iictrl.command_filter("v_cd", 10, outputs=["x1", "x1_dot"],
                                  name="dup")
    with pytest.raises(ValueError, match="'x1' is an output of both"):
        iictrl.closed_loop([plant, other])
    with pytest.raises(ValueError, match="block names must be unique"):
        iictrl.closed_loop([plant, iictrl.mds_plant()])


def test_algebraic_loop_is_detected():
    a = ct.nlsys(None, lambda t, x, u, p: u, inputs="y", outputs="z",
                 name="a")
    b = ct.nlsys(None, lambda t, x, u, p: u, inputs="z", outputs="y",
                 name="b")
    with pytest.raises(ValueError, match="algebraic loop"):
        iictrl.closed_loop([a, b])
    # a block free of feedthrough breaks the loop
    b = iictrl.Block(None, lambda t, x, u, p: u, inputs="z", outputs="y",
                     name="b", feedthrough=False)
    iictrl.closed_loop([a, b])


def test_declaring_on_a_plain_python_control_block_is_deprecated():
    """set_feedthrough still works on a plain block for this release, with
    a DeprecationWarning (iictrl no longer sets attributes on
    python-control's objects; iictrl.Block holds the declaration)."""
    a = ct.nlsys(None, lambda t, x, u, p: u, inputs="y", outputs="z",
                 name="a")
    b = ct.nlsys(None, lambda t, x, u, p: u, inputs="z", outputs="y",
                 name="b")
    with pytest.warns(DeprecationWarning, match="iictrl.Block"):
        set_feedthrough(b, False)
    iictrl.closed_loop([a, b])
    blk = iictrl.Block(None, lambda t, x, u, p: u, inputs="z", outputs="y")
    assert set_feedthrough(blk, False).feedthrough is False


def test_initial_state_by_name():
    sys = mds_closed_loop("sigma")
    x0 = iictrl.initial_state(sys)
    lab = sys.state_labels
    assert x0[lab.index("ctrl_thetahat_inv_m")] == 2.0
    assert x0[lab.index("ctrl_thetahat_kp_m")] == 1.0
    assert x0[lab.index("mds_x1")] == 0.0
    x1 = iictrl.initial_state(sys, {"mds.x1": 0.5, "ctrl_xi_x2": -1.0})
    assert x1[lab.index("mds_x1")] == 0.5
    assert x1[lab.index("ctrl_xi_x2")] == -1.0
    with pytest.raises(ValueError, match="unknown state 'mds.x9'"):
        iictrl.initial_state(sys, {"mds.x9": 1.0})


def test_operating_point_and_linearization_of_the_mds_loop():
    """find_operating_point / linearize work on the closed loop.

    σ-modification makes the equilibrium isolated: dθ̂/dt = 0 forces
    θ̂ + β = θ0 there. (With the paper's θ0 = 0 that equilibrium has
    ĝ_2 = 0, where the law is singular, so the σ-centre is put at the true
    θ here.) At that equilibrium x1 = r and the linearization must be
    asymptotically stable with unit DC gain from r to x1.
    """
    import dataclasses
    truth = MDSSettings().true_parameters()
    s = dataclasses.replace(MDSSettings(), theta_c=tuple(
        truth[p] for p in ("est_kp_m", "est_kv_m", "est_d_m", "est_inv_m")))
    sys = mds_closed_loop("sigma", s)
    resp = iictrl.simulate(sys, np.linspace(0, 30, 301), {"r": 1.0})
    # from the 30-s state python-control's default solver (Powell's hybrid
    # method) stalls with SciPy 1.17 (it converged with earlier SciPy);
    # Levenberg–Marquardt gets there, and refine_equilibrium retries so
    op = ct.find_operating_point(sys, resp.states[:, -1], [1.0, 0.0],
                                 root_method="lm", return_result=True)
    assert op.result.success
    from iictrl.margins import refine_equilibrium
    xeq, res = refine_equilibrium(sys, resp.states[:, -1], [1.0, 0.0],
                                  tol=1e-9)
    assert res < 1e-9
    np.testing.assert_allclose(xeq, op.states, atol=1e-4)
    assert np.abs(sys.dynamics(0, xeq, [1.0, 0.0])).max() < 1e-9
    assert xeq[sys.state_labels.index("mds_x1")] == pytest.approx(1.0,
                                                                  abs=1e-9)
    lin = ct.linearize(sys, xeq, [1.0, 0.0], copy_names=True)
    assert lin.state_labels == sys.state_labels
    assert lin.output_labels == sys.output_labels
    assert np.max(np.linalg.eigvals(lin.A).real) < 0
    # DC gain r -> x1 is 1: within finite-difference accuracy
    dc = ct.ss(lin.A, lin.B, lin.C, lin.D)
    g = np.real(dc(0))[sys.output_labels.index("x1"), 0]
    assert g == pytest.approx(1.0, abs=1e-3)
