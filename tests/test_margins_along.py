"""Frozen-loop margins along a run (issue 35): margins_along against
loop_margins at each instant, its worst values and the instants a limit
makes meaningless; the command line's --along. On the tests' own arm."""

import json
from pathlib import Path

import numpy as np
import pytest

import iictrl
from iictrl.cli import main
from iictrl.margins import (ALONG_WORST, cut_loop_transfers, loop_margins,
                            margins_along, state_at)

import arm_loop

ARM = str(Path(__file__).with_name("arm_loop.py")) + ":loop"


@pytest.fixture(scope="module")
def run():
    loop = arm_loop.loop()
    T = np.linspace(0.0, 3.0, 301)
    return loop, iictrl.simulate(loop, T, {"r": 3.0})


def _at(loop):
    return lambda x, u: cut_loop_transfers(loop, ["arm.v"], x, u)


def test_each_instant_is_the_frozen_loop_there(run):
    loop, resp = run
    times = [0.5, 1.25, 2.5]
    out = margins_along(resp, times, _at(loop))
    assert out["times"] == times and out["skipped"] == []
    rows = out["loops"]["arm.v"]
    assert rows["t"] == times
    for k, t in enumerate(times):
        x, u = state_at(resp, t)
        m = loop_margins(cut_loop_transfers(loop, ["arm.v"], x, u)["arm.v"])
        assert rows["phase_margin"][k] == m["phase_margin"]
        assert rows["delay_margin"][k] == m["delay_margin"]
        assert rows["disk_margin"][k] == m["disk_margin"]
        assert rows["gain_margin_upper_dB"][k] == pytest.approx(
            20 * np.log10(m["gain_margin_upper"]), rel=1e-12)
    worst = out["worst"]["arm.v"]
    for key, how in ALONG_WORST.items():
        if key not in worst:
            continue
        v = np.asarray(rows[key], float)
        j = int(np.nanargmin(v) if how == "min" else np.nanargmax(v))
        assert worst[key] == {"value": v[j], "t": times[j]}
    assert worst["closed_loop_stable"] == {"value": True, "t": None}


def test_instants_at_a_limit_are_skipped_with_the_reason(run):
    """With r = 3 rad the current and voltage filters sit at their limits
    early on: no linear loop exists there, and the instant says why."""
    loop, resp = run
    out = margins_along(resp, [0.05, 0.1, 2.5], _at(loop))
    assert out["loops"]["arm.v"]["t"] == [2.5]
    assert [s["t"] for s in out["skipped"]] == [0.05, 0.1]
    assert {s["loop"] for s in out["skipped"]} == {None}
    assert "command filter 'i_filter'" in out["skipped"][0]["reason"]
    with pytest.raises(ValueError, match="at least one instant"):
        margins_along(resp, [], _at(loop))
    # per loop, with the limits recorded: allowed saturation gives the
    # loop as it is, its limits named
    from iictrl.filters import active_limits
    from iictrl.margins import frozen_loop, loop_transfer

    def sat(x, u):
        fr, xo, uo = frozen_loop(loop, x, u, "integrators",
                                 cut={"arm.v": "v_injected"})
        return loop_transfer(fr, xo, uo, ["v_injected"], ["v_act"],
                             allow_saturated=True)
    out = margins_along(resp, [0.1, 2.5], {"arm.v": sat},
                        limits=lambda x, u: [a["filter"] for a in
                                             active_limits(loop, x, u)])
    assert out["limits"][0]["active"] and not out["limits"][1]["active"]
    assert out["loops"]["arm.v"]["t"] + [s["t"] for s in out["skipped"]] \
        in ([0.1, 2.5], [2.5, 0.1])


def test_the_command_line_gives_margins_along_a_run(tmp_path, capsys):
    code = main(["margins", "--loop", ARM, "--cut", "arm.v", "--input",
                 "r=0.8", "--along", "0.5:2:0.5", "--json", "--plot",
                 str(tmp_path)])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert out["times"] == [0.5, 1.0, 1.5, 2.0]
    w = out["worst"]["arm.v"]["phase_margin"]
    assert w["value"] == min(out["loops"]["arm.v"]["phase_margin"])
    assert (tmp_path / "margins_along.png").stat().st_size > 10000
    assert main(["margins", "--loop", ARM, "--cut", "arm.v", "--input",
                 "r=0.8", "--along", "0.5:2:0.5", "--at", "1"]) == 2
    assert "exclude each other" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["margins", "--loop", ARM, "--cut", "arm.v", "--along",
              "2:1:0.5"])


@pytest.mark.slow
def test_the_ahv_margins_along_the_climb(capsys):
    """iictrl margins --system ahv --along: the hard case's first 5 s of
    the Fig. 5 manoeuvre; the throttle command at its limit is named at
    the instants it holds, and the worst of each loop is the minimum of
    its rows."""
    code = main(["margins", "--system", "ahv", "--case", "paper",
                 "--along", "0:5:2.5", "--json"])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert out["times"] == [0.0, 2.5, 5.0]
    de = out["loops"]["delta_e"]
    assert out["worst"]["delta_e"]["phase_margin"]["value"] == min(
        de["phase_margin"])
    at5 = next(x for x in out["limits"] if x["t"] == 5.0)
    assert any("phi_filter" in a for a in at5["active"])
    assert set(out["loops"]) == {"delta_e", "phi", "mimo"}
