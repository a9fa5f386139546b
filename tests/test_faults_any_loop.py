"""Faults at any named signal of any loop (issue 34): stuck, loss of
effectiveness, added delay, noise and a changed rate limit, on the tests'
own three-step arm (tests/arm_loop.py), not the MDS or the AHV."""

import pickle

import control as ct
import numpy as np
import pytest

import iictrl
from iictrl import (Delay, LossOfEffectiveness, Noise, RateLimit, Stuck,
                    fault_inputs, inject_faults)

import arm_loop

T = np.linspace(0.0, 3.0, 601)           # s, 5 ms grid


@pytest.fixture(scope="module")
def arm():
    return arm_loop.loop()


@pytest.fixture(scope="module")
def healthy(arm):
    return iictrl.simulate(arm, T, {"r": 0.8})


def _run(loop, faults=(), seed=0, backend=None):
    U = {"r": 0.8, **fault_inputs(faults, T, np.random.default_rng(seed))}
    sys = loop if backend is None else iictrl.compile_system(loop, backend)
    return iictrl.simulate(sys, T, U)


def test_a_stuck_value_replaces_the_signal_in_its_window_only(arm,
                                                              healthy):
    fault = Stuck("v_act", 1.0, 2.0, value=0.5)
    loop = inject_faults(arm, fault)
    assert loop.output_labels[-1] == "v_act_stuck"
    # the plant reads the faulty signal, the motor still outputs v_act
    assert loop.wiring["aliases"]["arm.v"] == "v_act_stuck"
    resp = _run(loop)
    y, v = resp.outputs["v_act_stuck"], resp.outputs["v_act"]
    inside = (T >= 1.0) & (T < 2.0)
    assert np.all(y[inside] == 0.5)
    assert np.array_equal(y[~inside], v[~inside])
    # before the onset the loop is the healthy one (to the solver's
    # tolerance: the same equations, one more block)
    before = T < 1.0
    np.testing.assert_allclose(resp.outputs["q"][before],
                               healthy.outputs["q"][before], atol=1e-6)
    assert np.abs(resp.outputs["q"][T > 1.5] - healthy.outputs["q"][
        T > 1.5]).max() > 1e-3          # and then it is not


def test_a_stuck_signal_holds_its_onset_value(arm):
    """Without a value, the signal holds what it was at the onset (the
    tracker's value: the signal low-passed at `track`). Here the
    reference x_d the controller reads, a smooth signal."""
    fault = Stuck("x_d", 0.5, 1.5, track=400.0)
    resp = _run(inject_faults(arm, fault))
    y, x_d = resp.outputs["x_d_stuck"], resp.outputs["x_d"]
    inside = (T >= 0.5) & (T < 1.5)
    held = y[inside]
    # held (its derivative is 0 there); what varies, 5e-9 here, is the
    # adaptive solver's dense output in the step that straddles the onset
    assert np.ptp(held) < 1e-6 * abs(held[0])
    onset = np.interp(0.5, T, x_d)
    rate = np.interp(0.5, T, resp.outputs["x_d_dot"])
    # a first-order tracker lags a ramp by rate/track
    assert held[0] == pytest.approx(onset - rate / 400.0, abs=2e-4)
    assert np.array_equal(y[~inside], x_d[~inside])


def test_a_loss_of_effectiveness_scales_the_signal_from_its_onset(arm):
    resp = _run(inject_faults(arm, LossOfEffectiveness("arm.v", 0.6,
                                                       start=1.0)))
    y, v = resp.outputs["v_act_scaled"], resp.outputs["v_act"]
    on = T >= 1.0
    np.testing.assert_array_equal(y[on], v[on] * 0.6)
    np.testing.assert_array_equal(y[~on], v[~on])
    # the adaptive loop takes back most of a 40 % loss of b2
    assert abs(resp.outputs["q"][-1] - 0.8) < 0.02


def test_an_added_delay_is_the_pade_approximation_and_delays(arm):
    fault = Delay("arm.v", 0.002, order=3)
    loop = inject_faults(arm, fault)
    blk = next(b for b in loop.syslist if b.name == "fault_v_act_delayed")
    # the block's transfer function is python-control's Padé of 2 ms
    lin = blk.linearize([0.0] * blk.nstates, [0.0])
    num, den = ct.pade(0.002, 3)
    w = np.logspace(0, 3.5, 30)
    np.testing.assert_allclose(ct.ss2tf(lin)(1j * w),
                               ct.tf(num, den)(1j * w), rtol=1e-9)
    resp = _run(loop)
    y, v = resp.outputs["v_act_delayed"], resp.outputs["v_act"]
    late = T > 0.5                      # the smooth part of the run
    np.testing.assert_allclose(y[late], np.interp(T[late] - 0.002, T, v),
                               atol=2e-3 * np.abs(v).max())


def test_a_delay_starts_at_rest_on_its_initial_value(arm):
    """At rest on `initial`: its output is `initial` for that input (no
    transient from a delay line starting at zero)."""
    blk = Delay("u", 0.05, order=4, initial=2.5).block("u", "u_delayed",
                                                      "d")
    x0 = np.zeros(blk.nstates)
    assert blk.output(0.0, x0, [2.5])[0] == pytest.approx(2.5, abs=1e-12)
    np.testing.assert_allclose(blk.dynamics(0.0, x0, [2.5]), 0.0,
                               atol=1e-12)


def test_noise_is_added_from_its_own_input(arm):
    fault = Noise("q", 0.002)
    loop = inject_faults(arm, fault)
    assert "n_q" in loop.input_labels
    assert loop.wiring["defaults"]["n_q"] == 0.0
    U = fault_inputs([fault], T, np.random.default_rng(3))
    assert U["n_q"].std() == pytest.approx(0.002, rel=0.15)
    # (fixed-step RK4 on the 5 ms grid, the noise held per sample: an
    # adaptive solver restarts at every sample)
    res = iictrl.simulate_batch(loop, T, {"r": 0.8, **U}, n=1,
                                outputs=["q", "q_noisy"])
    q, q_noisy = res.outputs[0]
    np.testing.assert_allclose(q_noisy - q, U["n_q"], atol=1e-12)
    # the controller reads the noisy angle, the plant is unchanged
    assert loop.wiring["aliases"]["ctrl.q"] == "q_noisy"
    assert abs(q[-1] - 0.8) < 0.02


def test_held_noise_samples_are_held(arm):
    noise = iictrl.WhiteNoise(1.0, hold=0.05)
    n = noise(T, np.random.default_rng(0))
    assert len(np.unique(n)) == pytest.approx(len(T) * 0.005 / 0.05, abs=2)


def test_a_rate_limit_change_rebuilds_the_filter(arm):
    loop = inject_faults(arm, RateLimit("u_c", factor=0.25))
    chans = {c["filter"]: c for c in iictrl.filters.filter_channels(loop)}
    assert chans["u_filter"]["rate"] == 150.0
    assert chans["w_filter"]["rate"] == 30.0      # others untouched
    resp = _run(loop)
    assert np.abs(resp.outputs["u_c_dot"]).max() <= 150.0 * (1 + 1e-9)
    same = inject_faults(arm, RateLimit("u_filter", rate=150.0))
    assert iictrl.filters.filter_channels(same) == \
        iictrl.filters.filter_channels(loop)


@pytest.mark.slow
def test_faults_chain_and_run_alike_on_every_backend(arm):
    pytest.importorskip("numba")
    faults = [LossOfEffectiveness("arm.v", 0.7, 1.0),
              Noise("arm.v", 0.01, hold=0.01), Delay("w", 0.001)]
    loop = inject_faults(arm, *faults)
    # chained in order: the plant reads noise on the scaled signal
    assert loop.wiring["aliases"]["arm.v"] == "v_act_scaled_noisy"
    ref = _run(loop, faults)
    fast = _run(loop, faults, backend="numba")
    np.testing.assert_allclose(fast.outputs["q"], ref.outputs["q"],
                               atol=1e-5)
    again = pickle.loads(pickle.dumps(loop))
    x0 = iictrl.initial_state(loop)
    u = [0.8, 0.01]
    np.testing.assert_array_equal(again.dynamics(0.5, x0, u),
                                  loop.dynamics(0.5, x0, u))


def test_bad_faults_are_named(arm):
    with pytest.raises(ValueError, match=r"'v_ac' is neither.*v_act"):
        inject_faults(arm, Stuck("v_ac", 1.0))
    with pytest.raises(ValueError, match=r"factor must be a number in "
                                         r"\[0, 1\]"):
        LossOfEffectiveness("arm.v", 1.5)
    with pytest.raises(ValueError, match="stop must be > start"):
        Stuck("arm.v", 2.0, 1.0)
    with pytest.raises(ValueError, match="start must be a finite time"):
        Stuck("arm.v", -1.0)
    with pytest.raises(ValueError, match="delay must be finite and > 0"):
        Delay("arm.v", 0.0)
    with pytest.raises(ValueError, match="order must be an integer"):
        Delay("arm.v", 0.01, order=0)
    with pytest.raises(ValueError, match="exactly one of rate and factor"):
        RateLimit("u_c")
    with pytest.raises(ValueError, match="neither a command filter"):
        inject_faults(arm, RateLimit("arm", rate=1.0))
    with pytest.raises(ValueError, match="already in the loop"):
        inject_faults(arm, Stuck("arm.v", 1.0), Stuck("v_act", 1.0))
    with pytest.raises(TypeError, match="must be iictrl faults"):
        inject_faults(arm, "stuck")
    with pytest.raises(ValueError, match="not made by iictrl.closed_loop"):
        inject_faults(iictrl.mds_plant(), Stuck("u", 1.0))


def test_a_campaign_of_a_faulty_loop(tmp_path):
    """The campaign machinery takes a faulty loop like any other: its
    noise input by a WhiteNoise, drawn per case."""
    fault = Noise("q", 0.002)
    loop = inject_faults(arm_loop.loop(), fault)
    camp = iictrl.Campaign(loop, {"arm.b2": (3.5, 6.5)},
                           inputs={"r": 0.8, **fault.inputs()},
                           horizon=3.0, dt=0.005,
                           metrics=[iictrl.Tracking("q", "x_d", tol=0.02)])
    out = iictrl.run_campaign(str(tmp_path / "f.sqlite"), camp, 4,
                              workers=1, progress=False, backend="numpy")
    assert out["status"] == {"ok": 4}
