"""Hostile and unlucky inputs (issue 13): bounded reads and allocations,
overflowing parameter files, invariants on every route, no silent open
loop, outputs that do not follow symlinks.

Each test is a probe of the hardening review; the error must be one line
naming the argument (CLI: exit 2, no traceback), and nothing is written.
"""

import os

import numpy as np
import pytest

import iictrl
from iictrl.cli import main
from iictrl.plants.ahv_params import AHVParameters
from iictrl.studies.mds import mds_closed_loop


def _one_line_error(capsys, command):
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    assert err.startswith(f"iictrl {command}: error:"), err
    return err


# -- parameter files ---------------------------------------------------------
def _files(tmp):
    (tmp / "zero.json").symlink_to("/dev/zero")
    os.mkfifo(tmp / "fifo.json")
    (tmp / "huge.json").write_text(" " * (2 << 20))
    (tmp / "digits.json").write_text('{"m": 1' + "0" * 400 + "}")
    (tmp / "vref.json").write_text('{"V_ref": 1e200}')
    (tmp / "deep.json").write_text("[" * 100000)
    (tmp / "deep.toml").write_text("a = " + "[" * 100000)
    (tmp / "binary.toml").write_bytes(b"\x00\xff\xfe\x01")
    (tmp / "scale.json").write_text('{"scale": {"CL_alpha": -3}}')
    (tmp / "scale0.json").write_text('{"scale": {"CM_de": 0}}')


PARAM_FILES = [
    ("zero.json", "is not a regular file"),
    ("fifo.json", "is not a regular file"),
    ("huge.json", "at most 1048576 are read"),
    ("digits.json", "m must be finite"),
    ("vref.json", "V_ref = 1e+200 ft/s"),
    ("deep.json", "not valid JSON: nested too deeply"),
    ("deep.toml", "not valid TOML: nested too deeply"),
    ("binary.toml", "not valid TOML: not UTF-8"),
    ("scale.json", "scale['CL_alpha'] must be in (0, 11]"),
    ("scale0.json", "scale['CM_de'] must be in (0, 11]"),
    ("", "must end in .json or .toml, got ''"),
]


@pytest.mark.parametrize("name,message", PARAM_FILES,
                         ids=[n or "empty" for n, _ in PARAM_FILES])
def test_parameter_files_are_bounded_and_named(tmp_path, monkeypatch,
                                              capsys, name, message):
    monkeypatch.chdir(tmp_path)
    _files(tmp_path)
    assert main(["trim", "--params", name]) == 2
    assert message in _one_line_error(capsys, "trim")


# -- invariants on every route ------------------------------------------------
def test_numpy_scalars_are_accepted_and_huge_uncertainty_refused():
    p = AHVParameters(m=np.float32(300.0), Iyy=np.int64(500000))
    assert p.m == 300.0 and type(p.m) is float
    q = p.with_uncertainty(L=np.float32(-0.25), CM_de=np.int64(0))
    assert q.scale["CL_alpha"] == pytest.approx(0.75)
    with pytest.raises(ValueError, match=r"ΔC\['L'\] must be in \(-1, 10\]"):
        p.with_uncertainty(L=1e300)
    with pytest.raises(ValueError, match=r"must be in \(0, 11\]"):
        AHVParameters(scale={"CL_alpha": -3.0})
    # compounded past the largest factor: refused by one case and in a
    # batch (naming the draw), whose factors are each case's
    big = p.with_uncertainty(L=9.0)
    with pytest.raises(ValueError, match=r"must be in \(0, 11\]"):
        big.with_uncertainty(L=0.5)
    with pytest.raises(ValueError, match=r"draw 1: scale\['CL_alpha'\] "
                                         r"must be in \(0, 11\]"):
        big.with_uncertainty_batch([{"L": 0.0}, {"L": 0.5}])
    draws = [{"L": -0.25}, {"CM_de": 0.1, "T": 0.3}]
    batch = p.with_uncertainty_batch(draws)
    for k, d in enumerate(draws):
        one = p.with_uncertainty(d).scale
        assert {n: float(v[k]) for n, v in batch.scale.items()} == \
            {n: one.get(n, 1.0) for n in batch.scale}
    with pytest.raises(TypeError, match="m must be a real number"):
        AHVParameters(m=True)


def test_run_time_overrides_get_the_factory_checks():
    loop = mds_closed_loop("sigma")
    T = np.linspace(0, 0.01, 3)
    with pytest.raises(ValueError, match="block 'mds': m must be > 0"):
        iictrl.simulate(loop, T, {"r": 1.0}, params={"m": -5})
    with pytest.raises(ValueError, match=r"unknown parameter\(s\) \['mds'\]; "
                                         r"the parameters of this system are "
                                         r"\['d', 'k_p', 'k_v', 'm'\]"):
        iictrl.simulate(loop, T, {"r": 1.0}, params={"mds": {"m": 3}})
    cs = iictrl.compile_system(loop)
    with pytest.raises(ValueError, match=r"params\['mds'\]: unknown "
                                         r"parameter\(s\) \['mass'\]"):
        cs.set_params({"mds": {"mass": 3.0}})
    with pytest.raises(ValueError, match="block 'mds': d must be finite"):
        iictrl.simulate(cs, T, {"r": 1.0}, params={"d": np.inf})
    resp = iictrl.simulate(loop, T, {"r": 1.0}, params={"m": np.float32(4)})
    assert np.isfinite(resp.outputs["x1"]).all()


def test_ahv_overrides_must_be_parameters():
    from iictrl.plants.ahv import ahv_rigid
    from iictrl.backends.ordered import check_params
    with pytest.raises(TypeError, match="ahv must be an AHVParameters"):
        check_params([ahv_rigid()], {"ahv": {"m": 300}})


# -- no silent open loop ------------------------------------------------------
def _two_state_plant():
    """A user's own plant: θ̇ = ω, ω̇ = u (a double integrator)."""
    def upd(t, x, u, params):
        return np.array([x[1], u[0]])
    return iictrl.Block(
        upd, lambda t, x, u, p: x, inputs=["u"], outputs=["theta", "omega"],
        states=["theta", "omega"], name="wingrock", feedthrough=False)


def _pd():
    import control as ct
    return ct.nlsys(None, lambda t, x, u, p: np.array(
        [-4.0 * (u[0] - u[2]) - 3.0 * u[1]]), inputs=["theta", "omega",
                                                      "theta_r"],
        outputs=["u_c"], name="pd")


def test_a_misspelt_alias_is_an_error_with_near_matches():
    with pytest.raises(ValueError, match=r"aliases: 'wingrok.u' is not a "
                                         r"block input \(did you mean "
                                         r"\['wingrock.u'\]\?\)"):
        iictrl.closed_loop([_pd(), _two_state_plant()],
                           aliases={"wingrok.u": "u_c"}, inputs=["theta_r"])
    with pytest.raises(ValueError, match=r"is not an output of any block "
                                         r"\(did you mean \['u_c'\]\?\)"):
        iictrl.closed_loop([_pd(), _two_state_plant()],
                           aliases={"wingrock.u": "u_cc"}, inputs=["theta_r"])
    with pytest.raises(ValueError, match=r"cut: 'pd.thetta' is not a block "
                                         r"input \(did you mean"):
        iictrl.closed_loop([_pd(), _two_state_plant()],
                           aliases={"wingrock.u": "u_c"}, inputs=["theta_r"],
                           cut={"pd.thetta": "x"})


def test_an_undriven_block_input_is_an_error_unless_listed():
    with pytest.raises(ValueError, match=r"\['wingrock.u'\] are driven by no "
                                         r"block output: the loop would be "
                                         r"open"):
        iictrl.closed_loop([_pd(), _two_state_plant()], inputs=["theta_r"])
    # the user says so: u is an external input, the loop open on purpose
    open_loop = iictrl.closed_loop([_pd(), _two_state_plant()],
                                   inputs=["theta_r", "u"])
    assert open_loop.input_labels == ["theta_r", "u"]


def test_simulate_fills_only_declared_defaults():
    loop = iictrl.closed_loop([_pd(), _two_state_plant()],
                              aliases={"wingrock.u": "u_c"},
                              inputs=["theta_r"])
    T = np.linspace(0, 1, 11)
    with pytest.raises(ValueError, match=r"no value for input\(s\) "
                                         r"\['theta_r'\]"):
        iictrl.simulate(loop, T)
    with pytest.raises(ValueError, match="no value for input"):
        iictrl.backends.compiled.simulate_batch(loop, T, {}, n=2)
    mds = mds_closed_loop("sigma")
    with pytest.raises(ValueError, match=r"\['r'\]"):
        iictrl.simulate(mds, T)
    a = iictrl.simulate(mds, T, {"r": 1.0})             # Δ declared 0
    b = iictrl.simulate(mds, T, {"r": 1.0, "Delta": 0.0})
    np.testing.assert_array_equal(a.outputs, b.outputs)
    with pytest.raises(ValueError, match="defaults: 'Delt' is not an "
                                         "external input"):
        iictrl.closed_loop(mds.syslist, aliases={"mds.u": "u_c"},
                           inputs=["r", "Delta"], defaults={"Delt": 0.0})


def test_a_non_finite_batch_input_names_the_filter_channel():
    """A batch (channels x cases) used to raise IndexError here."""
    from iictrl.errors import NonFiniteSignalError
    filt = iictrl.command_filter(["a_cd", "b_cd"], [10.0, 10.0])
    X = np.zeros((4, 3))
    U = np.ones((2, 3))
    U[1, 2] = np.nan
    with pytest.raises(NonFiniteSignalError, match="input 'b_cd' is not "
                                                   "finite"):
        filt.updfcn(0.0, X, U, {})


# -- bounded outputs ----------------------------------------------------------
@pytest.mark.parametrize("argv,message", [
    (["reproduce", "fig2", "--out", "o", "--horizon", "1e9"],
     "horizon = 1e+09 s"),
    (["reproduce", "fig5", "--out", "o", "--horizon", "1e9"],
     "horizon = 1e+09 s"),
    (["reproduce", "fig2", "--out", "o", "--horizon", "1e-300"],
     "at least one output step"),
    (["compare", "--study", "mds", "--case", "noise", "--horizon", "1e9",
      "--out", "o"], "horizon = 1e+09 s"),
    (["compare", "--study", "mds", "--case", "disturbance",
      "--disturbance-horizon", "1e12", "--out", "o"],
     "disturbance horizon = 1e+12 s"),
])
def test_outputs_too_large_for_memory_are_refused_first(
        tmp_path, monkeypatch, capsys, argv, message):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = _one_line_error(capsys, argv[0])
    assert message in err
    if "memory" not in err:
        assert "1e-300" in err
    assert list(tmp_path.iterdir()) == []          # no folder, no file


def test_outputs_replace_a_planted_symlink_not_its_target(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    victim = tmp_path / "victim.txt"
    victim.write_text("keep me")
    (out / "fig2_metrics.json").symlink_to(victim)
    assert main(["reproduce", "fig2", "--out", str(out), "--horizon",
                 "1"]) == 0
    assert victim.read_text() == "keep me"
    link = out / "fig2_metrics.json"
    assert not link.is_symlink() and '"figure": "fig2"' in link.read_text()
    err = capsys.readouterr().err
    # a 1 s run has no t >= 5 s window: the log says which one it used
    assert "t>=5s" not in err and "t>=0.5s" in err
    assert not [p for p in os.listdir(out) if p.endswith(".tmp")]


def test_a_looping_symlink_output_is_named(tmp_path, capsys):
    (tmp_path / "a").symlink_to(tmp_path / "b")
    (tmp_path / "b").symlink_to(tmp_path / "a")
    assert main(["reproduce", "fig2", "--out", str(tmp_path / "a"),
                 "--horizon", "1"]) == 2
    assert "broken or looping" in _one_line_error(capsys, "reproduce")


def test_the_cli_does_not_print_the_theorem_warning(monkeypatch, capsys):
    """The studies' k_γ = 0.3 raised TheoremAssumptionWarning in every
    command that builds the AHV controllers (`iictrl faults` printed it);
    main() keeps it for library users only."""
    import warnings
    import iictrl.cli as cli
    from iictrl.adaptive import TheoremAssumptionWarning

    def builds_the_study(args):
        warnings.warn("k = 0.3 <= 1", TheoremAssumptionWarning)
        print("table")
    monkeypatch.setattr(cli, "_faults", builds_the_study)
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        assert main(["faults"]) == 0
    out = capsys.readouterr()
    assert out.out == "table\n" and out.err == ""
