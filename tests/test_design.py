"""Design files (issue 34): a loop's gains and settings as TOML that
rebuild the same loop, bit for bit; on the tests' own arm."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

import iictrl
from iictrl import (DeadZone, Design, Projection, StepGains,
                    SwitchingSigma)
from iictrl.cli import main

import arm_loop

HERE = Path(__file__).parent


def _tables(gains):
    from iictrl.design import _gains_table
    return [_gains_table(g, "g") for g in gains]


def test_a_design_round_trips_bit_for_bit():
    odd = [0.1 + 0.2, 1e-300, 2.0 ** -1074, 123456789.123456789, 1 / 3]
    gains = [StepGains(k=odd[0]),
             StepGains(k=4.0, r=[[1.0, 0.0], [0.0, 0.5]], sigma=odd[1:3],
                       theta_c={"a": odd[3], "b": -odd[4]},
                       theta_hat0=[1.0, 2.0], g_min=1e-5,
                       modification=(DeadZone(0.002),
                                     Projection([-1.0, 0.5], [1.0, 3.0]))),
             StepGains(k=6.0, r=[0.5], sigma=0.05,
                       modification=SwitchingSigma([2.0]),
                       estimator="lyapunov")]
    settings = {"omega": 2.0, "limits": [-3.0, np.inf], "name": "ärm \"1\"",
                "nested": {"a b": 1, "on": True}}
    d = Design(gains, settings, build="x.py:f", name="test")
    text = d.to_toml()
    back = Design.from_toml(text)
    assert _tables(back.gains) == _tables(gains)
    assert back.settings == {**settings, "limits": [-3.0, float("inf")]}
    assert (back.build, back.name) == ("x.py:f", "test")
    # floats are the same bits
    assert back.gains[0].k == odd[0]
    assert back.gains[1].sigma == odd[1:3]
    # the modifications are the same objects' values
    assert back.gains[1].modification == (DeadZone(0.002), Projection(
        [-1.0, 0.5], [1.0, 3.0]))
    # several controllers by name
    two = Design({"vctrl": gains[:1], "hctrl": gains[1:]})
    again = Design.from_toml(two.to_toml())
    assert list(again.gains) == ["vctrl", "hctrl"]
    assert _tables(again.gains["hctrl"]) == _tables(gains[1:])


def test_a_design_file_rebuilds_the_same_loop(tmp_path):
    shutil.copy(HERE / "arm_loop.py", tmp_path / "arm_loop.py")
    loop = arm_loop.loop()
    d = Design.of_loop(loop, build="arm_loop.py:loop_with_gains",
                       name="the tests' arm")
    assert _tables(d.gains) == _tables(arm_loop.design())
    d.save(tmp_path / "arm.toml")
    again = Design.load(tmp_path / "arm.toml").loop()   # path from the file
    rng = np.random.default_rng(2)
    x = iictrl.initial_state(loop) + 0.1 * rng.normal(size=loop.nstates)
    for t in (0.0, 1.3):
        np.testing.assert_array_equal(again.dynamics(t, x, [0.8]),
                                      loop.dynamics(t, x, [0.8]))
        np.testing.assert_array_equal(again.output(t, x, [0.8]),
                                      loop.output(t, x, [0.8]))


def test_the_command_line_takes_a_design_file(tmp_path, capsys):
    shutil.copy(HERE / "arm_loop.py", tmp_path / "arm_loop.py")
    Design.of_loop(arm_loop.loop(), build="arm_loop.py:loop_with_gains"
                   ).save(tmp_path / "arm.toml")
    code = main(["margins", "--loop", str(tmp_path / "arm.toml"), "--cut",
                 "arm.v", "--input", "r=0.8", "--at", "3", "--json"])
    assert code == 0
    m = json.loads(capsys.readouterr().out)["margins"]["arm.v"]
    assert m["closed_loop_stable"] and 0 < m["phase_margin"] < 180
    assert main(["margins", "--loop", str(tmp_path / "none.toml"), "--cut",
                 "arm.v"]) == 2
    assert "cannot be read" in capsys.readouterr().err


@pytest.mark.parametrize("text, match", [
    ("[[gains]]\nr = 1.0\n", "k is required"),
    ("[[gains]]\nk = 1.0\ngain = 2\n", r"unknown StepGains fields \['gain'\]"),
    ("[[gains]]\nk = 1.0\nmodification = [{kind = 'Magic'}]\n",
     "kind must be one of"),
    ("[design]\nbuild = 'x.py:f'\n", r"no \[\[gains\]\] table"),
    ("[gain]\nk = 1\n", r"unknown tables \['gain'\]"),
    ("[design]\nbiuld = 'x'\n[[gains]]\nk = 1.0\n", "unknown keys"),
    ("k = = 1", "not valid TOML"),
])
def test_a_bad_design_file_is_named(text, match):
    with pytest.raises(ValueError, match=match):
        Design.from_toml(text)


def test_a_design_needs_its_build_function_and_plain_settings():
    with pytest.raises(ValueError, match="names no build function"):
        Design([StepGains(k=1.0)]).loop()
    with pytest.raises(TypeError, match="cannot be written"):
        Design([StepGains(k=1.0)], {"f": print})
    with pytest.raises(TypeError, match="gains must be StepGains"):
        Design([1.0])
    with pytest.raises(ValueError, match="no ii_controller"):
        Design.of_loop(iictrl.closed_loop([iictrl.mds_plant()],
                                          inputs=["u", "Delta"]))
