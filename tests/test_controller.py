"""The I&I backstepping controller against the equations of docs/method.md.

Pointwise checks: the block's outputs and state derivatives equal the step
equations written out by hand below, at random states and inputs. The
tolerance 1e-12 is rounding error of a few dozen floating-point operations
on O(1..100) numbers.
"""

import warnings

import numpy as np
import pytest

import iictrl
from iictrl import StepGains, StrictFeedbackModel, StrictFeedbackStep
from iictrl.errors import NonFiniteSignalError, VanishingEffectivenessError

TOL = 1e-12


def _vec(sys, names, values):
    """Order a {name: value} dict as the system's signal list `names`."""
    assert set(values) == set(names)
    return np.array([values[n] for n in names])


def test_mds_controller_matches_hand_written_equations(rng):
    k1, k2 = 10.0, 5.0
    r = np.array([0.1, 0.1, 0.1, 0.01])
    sigma = np.array([2.0, 2.0, 2.0, 0.1])
    theta_c = rng.normal(size=4)
    gains = [StepGains(k=k1),
             StepGains(k=k2, r=r, sigma=sigma, theta_c=theta_c)]
    ctrl = iictrl.ii_controller(iictrl.mds_strict_feedback_model(), gains)
    for _ in range(20):
        x1, x2, u_c, xd, xd_dot, x2c, x2c_dot = rng.normal(size=7)
        th = rng.normal(size=4)
        th[3] = rng.uniform(0.5, 3.0)
        xi1, xi2 = rng.normal(size=2) * 0.3
        u = _vec(ctrl, ctrl.input_labels, dict(
            x1=x1, x2=x2, u_c=u_c, x_d=xd, x_d_dot=xd_dot, x2_c=x2c,
            x2_c_dot=x2c_dot))
        x = np.r_[th, xi1, xi2]

        # step 1: ẋ1 = x2 known (ĝ1 = 1), no estimates
        xt1 = x1 - xd
        xb1 = xt1 - xi1
        x2cd = -k1 * xt1 + xd_dot
        # step 2: Φ = [−x1, −x2, 1, u_c]
        xt2 = x2 - x2c
        xb2 = xt2 - xi2
        Phi = np.array([-x1, -x2, 1.0, u_c])
        beta = r * Phi * xb2
        est = th + beta
        g2 = est[3]
        ucd = (-k2 * xt2 - est[:3] @ Phi[:3] + x2c_dot - 1.0 * xb1) / g2
        xi1_dot = -k1 * xi1 + 1.0 * (x2c - x2cd + xi2)
        xi2_dot = -k2 * xi2 + g2 * (u_c - ucd)
        th_dot = r * Phi * (k2 * xb2 + 1.0 * xb1) - r * sigma * (est - theta_c)

        y = ctrl.output(0.0, x, u)
        expect_y = _vec(ctrl, ctrl.output_labels, dict(
            x2_cd=x2cd, u_cd=ucd, est_kp_m=est[0], est_kv_m=est[1],
            est_d_m=est[2], est_inv_m=est[3], xbar_x1=xb1, xbar_x2=xb2,
            ghat_x1=1.0, ghat_x2=g2))
        np.testing.assert_allclose(y, expect_y, rtol=TOL, atol=TOL)
        dx = ctrl.dynamics(0.0, x, u)
        np.testing.assert_allclose(dx, np.r_[th_dot, xi1_dot, xi2_dot],
                                   rtol=TOL, atol=TOL)


def _random_three_step_model():
    """A 3-step plant with drift terms, known entries and an extra signal."""
    step1 = StrictFeedbackStep(
        state="a", theta1=("p1", "p2"),
        phi1=lambda s: [np.sin(s["a"]), s["z"]],
        theta2=("q1",), phi2=lambda s: [1.0 + s["a"] ** 2],
        drift=lambda s: 0.5 * np.cos(s["a"]), signals=("z",))
    step2 = StrictFeedbackStep(
        state="b", theta2=("q2", "q3"), phi2=lambda s: [1.0, s["a"] * s["b"]],
        known={"q3": 0.7}, drift=lambda s: -s["z"] * s["b"])
    step3 = StrictFeedbackStep(
        state="c", theta1=("p3", "p4", "p5"),
        phi1=lambda s: [s["a"] * s["c"], s["b"], 1.0], known={"p4": 2.0},
        theta2=("q4",), phi2=lambda s: [2.0 + np.cos(s["c"])])
    return StrictFeedbackModel(steps=(step1, step2, step3), input="w")


def test_three_step_controller_matches_hand_written_equations(rng):
    model = _random_three_step_model()
    k = rng.uniform(1.5, 8.0, 3)
    r1, r2, r3 = (rng.uniform(0.05, 2.0, n) for n in (3, 1, 3))
    s1, s2, s3 = (rng.uniform(0.0, 1.0, n) for n in (3, 1, 3))
    c1, c2, c3 = (rng.normal(size=n) for n in (3, 1, 3))
    gains = [StepGains(k=k[0], r=r1, sigma=s1, theta_c=c1),
             StepGains(k=k[1], r=r2, sigma=s2, theta_c=c2),
             StepGains(k=k[2], r=np.diag(r3), sigma=s3, theta_c=c3)]
    ctrl = iictrl.ii_controller(model, gains, reference=("a_d", "a_d_dot"))
    assert ctrl.state_labels == [
        "thetahat_p1", "thetahat_p2", "thetahat_q1", "thetahat_q2",
        "thetahat_p3", "thetahat_p5", "thetahat_q4", "xi_a", "xi_b", "xi_c"]
    for _ in range(20):
        sig = dict(zip(ctrl.input_labels,
                       rng.normal(size=len(ctrl.input_labels))))
        a, b, c, z, w_c = (sig[n] for n in ("a", "b", "c", "z", "w_c"))
        th1 = rng.normal(size=3) + np.r_[0, 0, 2.0]     # p1, p2, q1
        th2 = rng.normal(size=1) + 2.0                   # q2
        th3 = rng.normal(size=3) + np.r_[0, 0, 2.0]     # p3, p5, q4
        xi = rng.normal(size=3) * 0.2
        x = np.r_[th1, th2, th3, xi]
        u = _vec(ctrl, ctrl.input_labels, sig)

        # step 1: ẋ_a = 0.5 cos a + [p1 p2]·[sin a, z] + q1 (1 + a²) b
        xt1 = a - sig["a_d"]
        xb1 = xt1 - xi[0]
        Phi1 = np.array([np.sin(a), z, (1 + a ** 2) * b])
        beta1 = r1 * Phi1 * xb1
        est1 = th1 + beta1
        g1 = est1[2] * (1 + a ** 2)
        f1 = 0.5 * np.cos(a) + est1[:2] @ Phi1[:2]
        # step 2: ẋ_b = −z b + (q2 + 0.7 a b) c, q3 = 0.7 known
        xt2 = b - sig["b_c"]
        xb2 = xt2 - xi[1]
        Phi2_est = np.array([1.0 * c])                    # only q2 adapted
        beta2 = r2 * Phi2_est * xb2
        est2 = th2 + beta2
        g2 = est2[0] * 1.0 + 0.7 * a * b
        f2 = -z * b
        # step 3: ẋ_c = [p3 p4 p5]·[a c, b, 1] + q4 (2 + cos c) w, p4 = 2
        xt3 = c - sig["c_c"]
        xb3 = xt3 - xi[2]
        Phi3_est = np.array([a * c, 1.0, (2 + np.cos(c)) * w_c])  # p3,p5,q4
        beta3 = r3 * Phi3_est * xb3
        est3 = th3 + beta3
        g3 = est3[2] * (2 + np.cos(c))
        f3 = est3[0] * a * c + 2.0 * b + est3[1] * 1.0

        b_cd = (-k[0] * xt1 - f1 + sig["a_d_dot"]) / g1
        c_cd = (-k[1] * xt2 - f2 + sig["b_c_dot"] - g1 * xb1) / g2
        w_cd = (-k[2] * xt3 - f3 + sig["c_c_dot"] - g2 * xb2) / g3
        xi_dot = [-k[0] * xi[0] + g1 * (sig["b_c"] - b_cd + xi[1]),
                  -k[1] * xi[1] + g2 * (sig["c_c"] - c_cd + xi[2]),
                  -k[2] * xi[2] + g3 * (w_c - w_cd)]
        th1_dot = r1 * Phi1 * (k[0] * xb1 - g1 * xb2) \
            - r1 * s1 * (est1 - c1)
        th2_dot = r2 * Phi2_est * (k[1] * xb2 + g1 * xb1 - g2 * xb3) \
            - r2 * s2 * (est2 - c2)
        th3_dot = r3 * Phi3_est * (k[2] * xb3 + g2 * xb2) \
            - r3 * s3 * (est3 - c3)

        y = dict(zip(ctrl.output_labels, ctrl.output(0.0, x, u)))
        expect = dict(b_cd=b_cd, c_cd=c_cd, w_cd=w_cd,
                      est_p1=est1[0], est_p2=est1[1], est_q1=est1[2],
                      est_q2=est2[0], est_p3=est3[0], est_p5=est3[1],
                      est_q4=est3[2], xbar_a=xb1, xbar_b=xb2, xbar_c=xb3,
                      ghat_a=g1, ghat_b=g2, ghat_c=g3)
        assert set(y) == set(expect)
        for name in expect:
            assert y[name] == pytest.approx(expect[name], rel=TOL, abs=TOL), \
                name
        dx = ctrl.dynamics(0.0, x, u)
        np.testing.assert_allclose(
            dx, np.r_[th1_dot, th2_dot, th3_dot, xi_dot], rtol=TOL, atol=TOL)


def test_sigma_zero_is_pure_ii(rng):
    """σ = 0 removes the leakage term and nothing else."""
    model = iictrl.mds_strict_feedback_model()
    pure = iictrl.ii_controller(model, [
        StepGains(k=10), StepGains(k=5, r=0.1, sigma=0.0)])
    sig = iictrl.ii_controller(model, [
        StepGains(k=10), StepGains(k=5, r=0.1, sigma=3.0)])
    x = np.r_[rng.normal(size=3), 1.5, rng.normal(size=2)]
    u = rng.normal(size=7)
    est = pure.output(0, x, u)[2:6]
    leak = 0.1 * 3.0 * est
    np.testing.assert_allclose(pure.dynamics(0, x, u)[:4] - leak,
                               sig.dynamics(0, x, u)[:4], rtol=TOL, atol=TOL)
    np.testing.assert_array_equal(pure.output(0, x, u), sig.output(0, x, u))


# -- argument checking -------------------------------------------------------

@pytest.mark.parametrize("kwargs, match", [
    (dict(k=0.0), r"k must be in \(0"),
    (dict(k=-2.0), r"k must be in \(0"),
    (dict(k=np.nan), "k must be finite"),
    (dict(k=5, g_min=0.0), "g_min"),
    (dict(k="5"), "k must be a real number"),
])
def test_step_gains_reject_bad_scalars(kwargs, match):
    with pytest.raises((ValueError, TypeError), match=match):
        StepGains(**kwargs)


def test_theorem_warning_is_about_sigma_not_k():
    """Re-derived, Theorem 1 holds for any k_j > 0 and needs σ > 0 on every
    estimated parameter (StepGains, Notes)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        StepGains(k=0.3, r=0.1, sigma=0.5)      # k < 1: inside the theorem
        StepGains(k=0.5)                        # estimates nothing
        StepGains(k=5, r=0.1, sigma=0.0, estimator="lyapunov")
    with pytest.warns(iictrl.TheoremAssumptionWarning,
                      match="outside Theorem 1.*sigma_l > 0.*any k_j > 0"):
        StepGains(k=5, r=[0.1, 0.1], sigma=[1.0, 0.0])


@pytest.mark.parametrize("gains, match", [
    (StepGains(k=5, r=[0.1, -0.1, 0.1, 0.1]), "r must be positive definite"),
    (StepGains(k=5, r=[0.1, 0.1, 0.1, 0.0]), "r must be positive definite"),
    (StepGains(k=5, r=np.ones((4, 4))), "r must be diagonal"),
    (StepGains(k=5, r=[0.1, 0.1]), "r must be a scalar, a length-4"),
    (StepGains(k=5, r=[0.1, np.nan, 0.1, 0.1]), "r must not contain NaN"),
    (StepGains(k=5, r=np.inf), "r must be finite"),
    (StepGains(k=5), "r must be given"),
    (StepGains(k=5, r=0.1, sigma=-1.0), "sigma must be >= 0"),
    (StepGains(k=5, r=0.1, sigma=[1, 1, 1, np.nan]), "sigma must not "
                                                       "contain NaN"),
    (StepGains(k=5, r=0.1, theta_hat0={"mass": 1}), "unknown parameter"),
    (StepGains(k=5, r=0.1, theta_c=[0, 0]), "theta_c must have shape"),
])
def test_builder_rejects_bad_gains(gains, match):
    with pytest.raises(ValueError, match=match):
        iictrl.ii_controller(iictrl.mds_strict_feedback_model(),
                             [StepGains(k=10), gains])


def test_builder_rejects_structural_errors():
    model = iictrl.mds_strict_feedback_model()
    with pytest.raises(ValueError, match="one StepGains per step"):
        iictrl.ii_controller(model, [StepGains(k=10)])
    with pytest.raises(TypeError, match="gains\\[1\\] must be a StepGains"):
        iictrl.ii_controller(model, [StepGains(k=10), {"k": 5}])
    with pytest.raises(TypeError, match="model must be a StrictFeedbackModel"):
        iictrl.ii_controller("mds", [StepGains(k=10)])
    with pytest.raises(ValueError, match="theta2 must name at least one"):
        StrictFeedbackStep(state="x")
    with pytest.raises(ValueError, match="known names"):
        StrictFeedbackStep(state="x", theta2=("g",), known={"h": 1})
    with pytest.raises(ValueError, match="unique across steps"):
        StrictFeedbackModel(steps=[StrictFeedbackStep("x", theta2=("g",)),
                                   StrictFeedbackStep("y", theta2=("g",))],
                            input="u")
    with pytest.raises(TypeError, match="phi1 must be callable"):
        StrictFeedbackStep(state="x", theta1=("a",), phi1=3.0, theta2=("g",))


def test_regressor_of_wrong_size_is_rejected():
    step = StrictFeedbackStep(state="x", theta1=("a", "b"),
                              phi1=lambda s: [s["x"]], theta2=("g",))
    model = StrictFeedbackModel(steps=[step], input="u")
    ctrl = iictrl.ii_controller(
        model, [StepGains(k=2, r=1.0, theta_hat0=[0, 0, 1])])
    with pytest.raises(ValueError, match="phi1 must return 2 values"):
        ctrl.output(0.0, np.r_[0, 0, 1.0, 0], np.zeros(4))


def test_nonfinite_input_is_named():
    ctrl = iictrl.ii_controller(iictrl.mds_strict_feedback_model(), [
        StepGains(k=10), StepGains(k=5, r=0.1, theta_hat0=[1, 1, 1, 2])])
    u = np.zeros(7)
    u[ctrl.input_labels.index("x2_c")] = np.inf
    with pytest.raises(NonFiniteSignalError, match="'x2_c'.*t = 1.25 s"):
        ctrl.output(1.25, np.r_[1, 1, 1, 2, 0, 0.0], u)


def test_vanishing_effectiveness_stops_the_run(mds_settings):
    """Strong leakage toward θ0 = 0 drives ĝ_2 = θ̂_2 + β_2 to zero."""
    import dataclasses
    from iictrl.studies.mds import mds_closed_loop
    s = dataclasses.replace(mds_settings, sigma=(0, 0, 0, 1000.0))
    sys = mds_closed_loop("sigma", s)
    T = np.linspace(0, 5, 501)
    with pytest.raises(VanishingEffectivenessError,
                       match=r"step 2 \(x2\).*\|ĝ\| < g_min = 0.001 at t = ") \
            as info:
        iictrl.simulate(sys, T, {"r": 1.0})
    err = info.value
    assert err.step == 2 and abs(err.value) < s.g_min
    assert f"t = {err.t:.6g} s" in str(err)
    # before the reported time the run is fine and ĝ_2 is on its way down
    # from 2 (its initial value) to the guard. Near ĝ = 0 the law divides
    # by ĝ and the loop is stiff: where the guard fires depends on the
    # solver's steps by a few percent (1.4857 s on a 5 s grid, 1.4533 s on
    # a grid ending at 1.456 s with SciPy 1.17), hence 0.9 t
    T_before = np.linspace(0, 0.9 * err.t, 200)
    resp = iictrl.simulate(sys, T_before, {"r": 1.0})
    g = resp.outputs["ghat_x2"]
    assert g[0] == pytest.approx(2.0)
    assert s.g_min <= g[-1] < 0.05


@pytest.mark.parametrize("estimator", ["ii", "lyapunov"])
@pytest.mark.parametrize("modification", [
    None, iictrl.SwitchingSigma(0.5), iictrl.EModification(),
    (iictrl.DeadZone(0.2), iictrl.Projection([-2, -2, -2, 0.5],
                                             [2, 2, 2, 4]))],
    ids=["sigma", "switching", "emod", "deadzone+projection"])
def test_one_case_is_a_batch_of_one(rng, modification, estimator):
    """The single-case law and the batch law are one function (ii_law):
    every case of a batch equals the same case alone, bit for bit."""
    gains = [StepGains(k=10),
             StepGains(k=5, r=[0.1, 0.1, 0.1, 0.01], sigma=[2, 2, 2, 0.1],
                       theta_hat0=[1, 1, 1, 2], modification=modification,
                       estimator=estimator)]
    ctrl = iictrl.ii_controller(iictrl.mds_strict_feedback_model(), gains)
    law = iictrl.controller_law(ctrl)
    n = 9
    X = rng.normal(size=(ctrl.nstates, n))
    X[ctrl.state_labels.index("thetahat_inv_m")] = rng.uniform(1.0, 3.0, n)
    U = rng.normal(size=(ctrl.ninputs, n))
    dX, Y = law.batch_update(0.4, X, U), law.batch_output(0.4, X, U)
    assert np.abs(dX).max() > 0 and np.isfinite(dX).all()
    for k in range(n):
        np.testing.assert_array_equal(ctrl.dynamics(0.4, X[:, k], U[:, k]),
                                      dX[:, k])
        np.testing.assert_array_equal(ctrl.output(0.4, X[:, k], U[:, k]),
                                      Y[:, k])


def test_an_integrator_step_is_a_known_gain_and_nothing_else(rng):
    """StrictFeedbackStep.integrator(x, g) is the step ẋ = g·x_next with
    nothing estimated: the controller equals the one written with the
    known gain spelled out, for any g."""
    g = float(rng.uniform(0.5, 3.0))
    step = StrictFeedbackStep.integrator("a", gain=g)
    assert (step.theta1, step.theta2, step.known) == ((), ("g_a",),
                                                      {"g_a": g})
    assert StrictFeedbackStep.integrator("a", name="kq").known == {"kq": 1.0}
    last = StrictFeedbackStep("b", theta2=("q",))
    spelled = StrictFeedbackStep("a", theta2=("G",), known={"G": g})
    gains = [StepGains(k=2.0), StepGains(k=3.0, r=[0.5], sigma=[0.1],
                                         theta_c=[1.0])]
    ours, hand = (iictrl.ii_controller(StrictFeedbackModel(
        steps=(first, last), input="w"), gains, reference=("a_d", "a_d_dot"))
        for first in (step, spelled))
    assert ours.state_labels == hand.state_labels
    for _ in range(5):
        x = np.r_[rng.uniform(0.5, 2.0), rng.normal(size=2)]   # θ̂_q, ξ
        u = rng.normal(size=ours.ninputs)
        np.testing.assert_array_equal(ours.output(0.0, x, u),
                                      hand.output(0.0, x, u))
        np.testing.assert_array_equal(ours.dynamics(0.0, x, u),
                                      hand.dynamics(0.0, x, u))
    # and the first virtual control is the hand formula
    # x_b,cd = (−k1 x̄_a + ẋ_a,d) / g  (no drift, nothing estimated)
    sig = dict(zip(ours.input_labels, rng.normal(size=ours.ninputs)))
    x = np.r_[1.0, 0.0, 0.0]
    y = dict(zip(ours.output_labels, ours.output(
        0.0, x, [sig[n] for n in ours.input_labels])))
    xbar_a = sig["a"] - sig["a_d"]
    assert y["b_cd"] == pytest.approx((-2.0 * xbar_a + sig["a_d_dot"]) / g,
                                      rel=1e-12)
