"""The command line on a user's own loop (issue 34, part): ``iictrl
margins --loop FILE.py:FUNCTION --cut BLOCK.INPUT``. The loop is the
tests' own velocity plant (not the MDS or AHV), written to a file as a
user would, from public names only."""

import json
import textwrap

import numpy as np
import pytest

import iictrl
from iictrl.cli import main

USER_FILE = textwrap.dedent('''
    import numpy as np
    import iictrl
    from iictrl import StepGains, StrictFeedbackModel, StrictFeedbackStep


    def velocity_update(t, x, u, p):
        v = x[0]
        return np.array([-0.3 + p.a * v * abs(v)
                         + p.b * (2 + np.cos(v)) * u[0]])


    def actuator_update(t, x, u, p):
        return np.array([(u[0] - x[0]) / p.tau])


    def phi1(s, p):
        return np.array([s[0] * abs(s[0])])


    def phi2(s, p):
        return np.array([2 + np.cos(s[0])])


    def drift(s, p):
        return p.d0


    def loop():
        plant = iictrl.fast_nlsys(velocity_update, None, states=["v"],
                                  inputs=["u"], name="vel",
                                  params={"a": -0.2, "b": 1.5})
        act = iictrl.fast_nlsys(actuator_update, None, states=["u_act"],
                                inputs=["u_c"], name="act",
                                params={"tau": 0.02})
        model = StrictFeedbackModel(steps=[StrictFeedbackStep(
            "v", theta1=("a",), phi1=iictrl.regressor(phi1, ["v"]),
            theta2=("b",), phi2=iictrl.regressor(phi2, ["v"]),
            drift=iictrl.regressor(drift, ["v"], params={"d0": -0.3}))],
            input="u")
        ctrl = iictrl.ii_controller(model, [StepGains(
            k=2.0, r=[1.0, 0.5], sigma=0.01, theta_c=[-0.1, 1.0],
            theta_hat0=[-0.1, 1.0])], reference=("v_d", "v_d_dot"))
        return iictrl.closed_loop(
            [iictrl.reference_prefilter(1.0, outputs=["v_d", "v_d_dot"]),
             ctrl, iictrl.command_filter("u_cd", 50, 1, -2.0, 2.0, 20.0),
             act, plant], aliases={"vel.u": "u_act"}, inputs=["r"])


    def not_a_loop():
        return 3
''')


@pytest.fixture
def user_file(tmp_path):
    path = tmp_path / "my_plant.py"
    path.write_text(USER_FILE)
    return path


def _api_margins(path, at, freeze="integrators"):
    """The same margins through the public API."""
    from iictrl._userload import build_loop
    from iictrl.margins import refine_equilibrium, state_at
    loop = build_loop(f"{path}:loop")
    x0, u = iictrl.initial_state(loop), np.array([1.0])
    if at == "equilibrium":
        x_op, _ = refine_equilibrium(loop, x0, u)
    else:
        T = np.linspace(0, at, int(round(at / 0.01)) + 1)
        x_op, u = state_at(iictrl.simulate(loop, T, {"r": 1.0}, x0), at)
    fr, xo, uo = iictrl.frozen_loop(loop, x_op, u, freeze,
                                    cut={"act.u_c": "u_c_injected"})
    return iictrl.loop_margins(iictrl.loop_transfer(
        fr, xo, uo, ["u_c_injected"], ["u_c"]))


@pytest.mark.parametrize("at", ["equilibrium", "2.5"])
def test_margins_of_a_users_loop_from_the_command_line(user_file, capsys,
                                                       at):
    assert main(["margins", "--loop", f"{user_file}:loop", "--cut",
                 "act.u_c", "--input", "r=1", "--at", at, "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    m = got["margins"]["act.u_c"]
    want = _api_margins(user_file, at if at == "equilibrium"
                        else float(at))
    assert m["phase_margin"] == pytest.approx(want["phase_margin"],
                                              rel=1e-9)
    assert m["closed_loop_stable"] == want["closed_loop_stable"]
    assert 0 < m["phase_margin"] < 180
    # the plain report names the cut and the point
    assert main(["margins", "--loop", f"{user_file}:loop", "--cut",
                 "act.u_c", "--input", "r=1", "--at", at]) == 0
    out = capsys.readouterr().out
    assert "act.u_c: GM" in out and "PM" in out


@pytest.mark.parametrize("argv,message", [
    (["--cut", "act.u_c"], "--input: give a value for ['r']"),
    ([], "--loop needs at least one --cut"),
    (["--cut", "act.nope", "--input", "r=1"], "is not a block input"),
    (["--cut", "act.u_c", "--input", "r=x"], "not a number"),
    (["--cut", "act.u_c", "--input", "q=1"], "NAME one of ['r']"),
], ids=["no-input", "no-cut", "bad-cut", "bad-value", "bad-name"])
def test_margins_loop_errors_are_one_line(user_file, capsys, argv,
                                          message):
    assert main(["margins", "--loop", f"{user_file}:loop"] + argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err, err


@pytest.mark.parametrize("spec,message", [
    ("nofile.py:loop", "cannot be read"),
    ("{f}:missing", "has no function 'missing'"),
    ("{f}:not_a_loop", "must return a loop made by iictrl.closed_loop"),
    ("{f}", "must be FILE.py:FUNCTION"),
    ("no_such_module_xyz:loop", "cannot be imported"),
])
def test_a_bad_loop_spec_is_named(user_file, capsys, spec, message):
    assert main(["margins", "--loop", spec.format(f=user_file), "--cut",
                 "act.u_c", "--input", "r=1"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err, err
