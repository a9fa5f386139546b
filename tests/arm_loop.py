"""A plant of the tests' own: a single-link arm driven by a DC motor.

Three steps and four unknown parameters, in strict-feedback form,

    q̇ = w                                  (known gain 1)
    ẇ = −a1 sin q − a2 w + b1 i              (a1, a2, b1 unknown)
    i̇ = −c i + b2 u                         (c known, b2 unknown)

with q the arm angle [rad], w its rate [rad/s], i the motor current [A]
and u the voltage command [V] through a first-order actuator. Written from
the own-plant tutorial and public names only; the campaign, margins and
command-line tests load it as a user's file (``arm_loop.py:loop``).
"""

import numpy as np

import iictrl
from iictrl import StepGains, StrictFeedbackModel, StrictFeedbackStep

TRUE = {"a1": 4.0, "a2": 0.5, "b1": 2.0, "b2": 5.0}
C = 3.0          # known current decay [1/s]


def arm_update(t, x, u, p):
    """[q̇ rad/s, ẇ rad/s², i̇ A/s] from x = [q, w, i] and the voltage."""
    q, w, i = x[0], x[1], x[2]
    return np.array([w, -p.a1 * np.sin(q) - p.a2 * w + p.b1 * i,
                     -p.c * i + p.b2 * u[0]])


def actuator_update(t, x, u, p):
    """The applied voltage's rate [V/s]: a lag of p.tau [s]."""
    return np.array([(u[0] - x[0]) / p.tau])


def _one(s, p):
    return np.array([1.0])


def _phi_w(s, p):
    return np.array([-np.sin(s[0]), -s[1]])


def _drift_i(s, p):
    return -p.c * s[0]


def model():
    """The arm's strict-feedback description (three steps)."""
    return StrictFeedbackModel(steps=[
        StrictFeedbackStep("q", theta2=("g_q",), known={"g_q": 1.0}),
        StrictFeedbackStep("w", theta1=("a1", "a2"),
                           phi1=iictrl.regressor(_phi_w, ["q", "w"]),
                           theta2=("b1",),
                           phi2=iictrl.regressor(_one, ["w"])),
        StrictFeedbackStep("i", theta2=("b2",),
                           phi2=iictrl.regressor(_one, ["i"]),
                           drift=iictrl.regressor(_drift_i, ["i"],
                                                  params={"c": C}))],
        input="u")


def design(k=(4.0, 6.0, 10.0), sigma=0.05):
    """The arm's gains, one StepGains per step."""
    return [StepGains(k=k[0]),
            StepGains(k=k[1], r=[1.0, 1.0, 0.5], sigma=sigma,
                      theta_c=[3.0, 0.4, 1.5], theta_hat0=[3.0, 0.4, 1.5]),
            StepGains(k=k[2], r=[0.5], sigma=sigma, theta_c=[4.0],
                      theta_hat0=[4.0])]


def loop_with_gains(gains):
    """The arm's closed loop with these gains: reference r [rad] -> q."""
    plant = iictrl.fast_nlsys(arm_update, None, states=["q", "w", "i"],
                              inputs=["v"], name="arm",
                              params={**TRUE, "c": C})
    act = iictrl.fast_nlsys(actuator_update, None, states=["v_act"],
                            inputs=["u_c"], name="motor",
                            params={"tau": 0.01})
    ctrl = iictrl.ii_controller(model(), gains)
    return iictrl.closed_loop(
        [iictrl.reference_prefilter(2.0), ctrl,
         iictrl.command_filter("w_cd", 40, 1, -3.0, 3.0, 30.0),
         iictrl.command_filter("i_cd", 60, 1, -4.0, 4.0, 200.0),
         iictrl.command_filter("u_cd", 80, 1, -12.0, 12.0, 600.0),
         act, plant],
        aliases={"arm.v": "v_act"}, inputs=["r"])


def loop(k=(4.0, 6.0, 10.0), sigma=0.05):
    """The arm's closed loop: reference r [rad] -> q."""
    return loop_with_gains(design(k, sigma))
