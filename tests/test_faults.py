"""Fault scenarios of the AHV loop (issue 8): each fault does what its
name says, and only from its onset; campaigns and the CLI accept them."""

import json
import warnings

import numpy as np
import pytest

from iictrl.studies.faults import FAULTS, SENSOR_NOISE, fault_loop
from iictrl.studies import ahv as study

pytestmark = pytest.mark.filterwarnings(
    "ignore::iictrl.adaptive.TheoremAssumptionWarning")


@pytest.fixture(scope="module")
def loops():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        s = study.AHVSettings()
        base = study.ahv_closed_loop("sigma", s)
        x0, _ = study.ahv_initial_state(base, s)
        return s, base, x0, {f: fault_loop(f, "ii-sigma", s)
                             for f in FAULTS}


def _u(sys, s, **extra):
    vals = {"V_r": s.V0 + s.dV, "h_r": s.h0 + s.dh, **extra}
    return np.array([vals.get(n, 0.0) for n in sys.input_labels])


def _block(sys, name):
    return next(b for b in sys.syslist if b.name == name)


def _sub(sys, x, name):
    for blk, so in zip(sys.syslist, sys.state_offset):
        if blk.name == name:
            return x[so:so + blk.nstates]
    raise KeyError(name)


@pytest.mark.parametrize("fault", ["elevator-loss", "thrust-loss"])
def test_coefficient_faults_act_from_their_onset_only(loops, fault, rng):
    s, base, x0, faulty = loops
    sys, xf = faulty[fault]
    np.testing.assert_array_equal(xf, x0)
    x = x0 * (1 + 1e-3 * rng.standard_normal(x0.size))
    u = _u(base, s)
    np.testing.assert_array_equal(sys.dynamics(49.9, x, u),
                                  base.dynamics(49.9, x, u))
    assert not np.allclose(sys.dynamics(50.0, x, u),
                           base.dynamics(50.0, x, u))
    plant = _block(sys, "ahv")
    p = plant.params["ahv"]
    after = plant.params["fault"].after(p).coefficients()
    before = p.coefficients()
    names = (["CM_de", "CL_de"] if fault == "elevator-loss" else
             [n for n in before if n.startswith("CT")])
    factor = 0.5 if fault == "elevator-loss" else 0.7
    for n in before:
        want = before[n] * (factor if n in names else 1.0)
        assert after[n] == pytest.approx(want, rel=1e-15)


def test_halved_rate_limits_and_the_stuck_elevator(loops):
    s, base, x0, faulty = loops
    for fault in ("actuator-rate-half", "elevator-stuck"):
        act = _block(faulty[fault][0], "actuators")
        # a huge command: the rate loop saturates at the rate limit
        x = np.array([0.5, 0.0, 0.1, 0.0])
        dx = act.dynamics(10.0, x, np.array([1e3, 1e3]))
        pole = act.updfcn.__dict__.get("dynamics", act.updfcn).pole
        rates = dx[1::2] / pole
        want = np.array([1.0, np.deg2rad(60.0)]) * (
            0.5 if fault == "actuator-rate-half" else 1.0)
        np.testing.assert_allclose(rates, want, rtol=1e-12)
    act = _block(faulty["elevator-stuck"][0], "actuators")
    x = np.array([0.5, 0.2, 0.1, 0.3])
    inside = act.dynamics(51.0, x, np.array([1.0, 1.0]))
    outside = act.dynamics(53.0, x, np.array([1.0, 1.0]))
    assert inside[2] == 0.0 and inside[3] == pytest.approx(-60.0 * 0.3)
    assert outside[2] == 0.3 and inside[0] == outside[0]


def test_delay_and_sensor_noise_are_neutral_at_rest(loops):
    """The delay starts at rest on the trim δe; with zero sensor noise the
    noisy loop has the nominal dynamics, and n_<s> shifts exactly the
    measured <s>_m."""
    s, base, x0, faulty = loops
    sys, xd = faulty["input-delay"]
    d = _sub(sys, sys.dynamics(0.0, xd, _u(sys, s)), "delay")
    np.testing.assert_allclose(d, 0.0, atol=1e-12)
    sys, xn = faulty["sensor-noise"]
    assert {f"n_{k}" for k in SENSOR_NOISE} <= set(sys.input_labels)
    np.testing.assert_allclose(sys.dynamics(0.0, xn, _u(sys, s)),
                               base.dynamics(0.0, x0, _u(base, s)),
                               rtol=1e-13, atol=1e-13)
    shifted = sys.dynamics(0.0, xn, _u(sys, s, n_V=1.0))
    assert not np.allclose(shifted, base.dynamics(0.0, x0, _u(base, s)))


@pytest.mark.slow
def test_a_fault_campaign_chunk_and_the_cli(tmp_path, capsys):
    """Sensor noise in a campaign (per-case noise, the static sensors
    block in the batch path) and `iictrl faults` for one fault."""
    from iictrl.studies.campaign import run_chunk
    from iictrl.cli import main
    rows = run_chunk("ahv-sensor-noise", 0, [5], horizon=61.0)
    assert len(rows) == 1 and rows[0]["status"] in ("ok", "diverged",
                                                    "limit violated")
    assert main(["faults", "--fault", "input-delay", "--law", "ii-sigma",
                 "--horizon", "61", "--out", str(tmp_path)]) == 0
    printed = capsys.readouterr().out
    assert "input-delay" in printed
    (row,) = json.loads((tmp_path / "faults.json").read_text())
    assert row["fault"] == "input-delay" and row["status"] in (
        "bounded", "diverged", "lost")
    assert main(["faults", "--horizon", "30"]) == 2
    with pytest.raises(ValueError, match="fault must be one of"):
        fault_loop("gremlins")
