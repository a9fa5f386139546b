"""The command line on a user's own loop (issue 34, part): ``iictrl
margins --loop FILE.py:FUNCTION --cut BLOCK.INPUT``. The loop is the
tests' own velocity plant (tests/test_fastsys.py, public names only; not
the MDS or AHV), named on the command line through a file of the user's
that builds it."""

import json
import textwrap

import numpy as np
import pytest

import iictrl
from iictrl.cli import main

# the user's file: the tests' velocity loop (tests/test_fastsys.py, public
# names only), as a module the user names on the command line
USER_FILE = textwrap.dedent('''
    from test_fastsys import _loop


    def loop():
        return _loop()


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


def test_margins_loop_plots_each_cut(user_file, tmp_path, capsys):
    out = tmp_path / "plots"
    assert main(["margins", "--loop", f"{user_file}:loop", "--cut",
                 "act.u_c", "--input", "r=1", "--plot", str(out)]) == 0
    assert (out / "margins_act.u_c.png").stat().st_size > 1000
