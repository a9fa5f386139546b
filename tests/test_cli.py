"""The ``iictrl reproduce`` command: files, columns, metrics, errors."""

import csv
import json
import subprocess
import sys

import numpy as np
import pytest

from iictrl.cli import main

REQUIRED = ["time", "x1", "x2", "x_d", "x2_c", "u_c", "est_kp_m", "est_kv_m",
            "est_d_m", "est_inv_m"]


def _read_csv(path):
    with open(path) as fh:
        rows = list(csv.reader(fh))
    return rows[0], np.array(rows[1:], dtype=float)


@pytest.mark.parametrize("fig, horizon", [("fig2", 6.0), ("fig3", 1.0)])
def test_reproduce_writes_png_csv_and_json(tmp_path, fig, horizon, capsys):
    out = tmp_path / "res"
    assert main(["reproduce", fig, "--out", str(out), "--horizon",
                 str(horizon), "--seed", "4"]) == 0
    assert (out / f"{fig}.png").stat().st_size > 10_000
    for law in ("sigma", "pure"):
        header, data = _read_csv(out / f"{fig}_{law}.csv")
        for col in REQUIRED:
            assert col in header, col
        t = data[:, header.index("time")]
        assert t[0] == 0 and t[-1] == pytest.approx(horizon)
        assert np.diff(t).max() <= 0.01 + 1e-12      # every 10 ms or finer
        assert np.isfinite(data).all()
    report = json.loads((out / f"{fig}_metrics.json").read_text())
    assert report["seed"] == 4
    for law in ("sigma", "pure"):
        m = report["laws"][law]
        for key in ("rms_error", "max_error", "tv_u_c", "tv", "limits"):
            assert key in m
        assert set(m["tv"]) == {"est_kp_m", "est_kv_m", "est_d_m",
                                "est_inv_m"}
        for sig in ("x2_c", "x2_c_dot", "u_c", "u_c_dot"):
            # rates: up to the solver's error (test_mds_study explains;
            # 300·rtol)
            tol = 3e-6 if sig.endswith("_dot") else 1e-9
            assert m["limits"][sig]["max_abs"] <= m["limits"][sig]["limit"] \
                * (1 + tol)
    assert "wrote" in capsys.readouterr().out


def test_fig3_csv_noise_depends_on_seed(tmp_path):
    cols = {}
    for seed in (1, 2):
        out = tmp_path / f"s{seed}"
        main(["reproduce", "fig3", "--out", str(out), "--horizon", "0.2",
              "--seed", str(seed)])
        header, data = _read_csv(out / "fig3_pure.csv")
        cols[seed] = data[:, header.index("Delta")]
    assert not np.array_equal(cols[1], cols[2])
    assert np.abs(cols[1]).max() > 10


@pytest.mark.parametrize("argv", [
    ["reproduce", "fig9", "--out", "x"],
    ["reproduce", "fig2"],
    ["reproduce", "fig2", "--out", "x", "--horizon", "-1"],
    ["reproduce", "fig2", "--out", "x", "--seed", "abc"],
    ["reproduce", "fig2", "--out", "x", "--horizon", "nan"],
])
def test_bad_options_exit_with_code_2(argv, capsys):
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    assert "error" in capsys.readouterr().err


def test_module_entry_point_runs():
    proc = subprocess.run([sys.executable, "-m", "iictrl", "--help"],
                          capture_output=True, text=True, check=True)
    assert "reproduce" in proc.stdout


def test_compare_writes_json_and_plots(tmp_path, capsys):
    """`iictrl compare --study mds --case disturbance --out DIR`: a short
    run of every law, JSON and PNG written, the table printed; bad
    combinations exit with 2."""
    import json
    out = tmp_path / "c"
    assert main(["compare", "--study", "mds", "--case", "disturbance",
                 "--disturbance-horizon", "40", "--workers", "2", "--out",
                 str(out)]) in (None, 0)
    printed = capsys.readouterr().out
    assert "bounded disturbance" in printed and "ii-projection" in printed
    data = json.loads((out / "compare_mds.json").read_text())
    assert set(data["disturbance"]["laws"]) >= {"ii-sigma", "lyap-pure"}
    assert (out / "compare_mds_disturbance.png").stat().st_size > 10000
    assert main(["compare", "--study", "ahv", "--resume"]) == 2
    assert "--resume needs --store-dir" in capsys.readouterr().err
    assert main(["compare", "--study", "ahv", "--horizon", "30"]) == 2
    assert "> 60" in capsys.readouterr().err


def _hostile_files(tmp):
    import sqlite3
    (tmp / "bad.json").write_text("{bad json")
    (tmp / "bad.toml").write_text("[coefficients\nCL_alpha = ")
    (tmp / "unknown.json").write_text('{"CL_nope": 1.0}')
    (tmp / "junk.sqlite").write_bytes(bytes(range(256)) * 8)
    con = sqlite3.connect(tmp / "foreign.sqlite")
    con.execute("CREATE TABLE t (x)")
    con.commit()
    con.close()
    (tmp / "afile").write_text("x")


HOSTILE = [
    (["trim", "--params", "missing.json"], "No such file"),
    (["trim", "--params", "bad.json"], "not valid JSON"),
    (["trim", "--params", "bad.toml"], "bad.toml"),
    (["trim", "--params", "unknown.json"], "CL_nope"),
    (["trim", "--params", "."], "must end in .json or .toml"),
    (["montecarlo", "--n", "2", "--store", "junk.sqlite"],
     "not an iictrl campaign store"),
    (["montecarlo", "--n", "2", "--store", "foreign.sqlite"],
     "not an iictrl campaign store (it holds ['table t']"),
    (["montecarlo", "--n", "2", "--store", "nodir/x/c.sqlite"],
     "does not exist"),
    (["montecarlo", "--n", "2", "--store", "c.sqlite", "--horizon", "30"],
     "horizon must be > 60"),
    (["montecarlo", "--store", "x.sqlite"], "--n is required"),
    (["reproduce", "fig2", "--out", "afile"], "is not a folder"),
    (["margins", "--system", "mds", "--plot", "afile"], "is not a folder"),
    (["compare", "--out", "afile"], "is not a folder"),
]


@pytest.mark.parametrize("argv,message", HOSTILE,
                         ids=[" ".join(a[:3]) for a, _ in HOSTILE])
def test_hostile_files_give_one_line_and_exit_2(tmp_path, monkeypatch,
                                                argv, message):
    """Missing, corrupt or foreign files and bad output paths: one line on
    stderr naming the problem, exit code 2, no traceback, and every file
    left as it was."""
    import hashlib
    monkeypatch.chdir(tmp_path)
    _hostile_files(tmp_path)
    before = {p.name: hashlib.sha256(p.read_bytes()).hexdigest()
              for p in tmp_path.iterdir()}
    proc = subprocess.run([sys.executable, "-m", "iictrl", *argv],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, proc.stderr
    err = proc.stderr.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    assert err.startswith(f"iictrl {argv[0]}: error:") and message in err
    after = {p.name: hashlib.sha256(p.read_bytes()).hexdigest()
             for p in tmp_path.iterdir()}
    assert after == before


MALFORMED = [
    ["trim", "--V", "fast"], ["trim", "--model", "balsa"],
    ["margins", "--system", "boat"], ["margins", "--freeze", "ice"],
    ["montecarlo", "--n", "-3", "--store", "x.sqlite"],
    ["montecarlo", "--n", "2", "--store", "x.sqlite", "--seed", "1.5"],
    ["montecarlo", "--n", "2", "--store", "x.sqlite", "--executor", "mpi"],
    ["compare", "--study", "rocket"], ["compare", "--seeds", "two"],
    ["compare", "--case", "sometimes"], ["reproduce", "all", "--out", "r",
                                          "--backend", "gpu"],
    ["frobnicate"],
]


@pytest.mark.parametrize("argv", MALFORMED, ids=[" ".join(a) for a in
                                                 MALFORMED])
def test_malformed_options_exit_2_without_traceback(argv, tmp_path,
                                                    monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert "error" in err and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


def test_version_prints_the_package_version(capsys):
    import iictrl
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"iictrl {iictrl.__version__}"


def test_quiet_silences_the_log_but_not_the_result(tmp_path, capsys):
    assert main(["reproduce", "fig2", "--out", str(tmp_path / "a"),
                 "--horizon", "1"]) == 0
    loud = capsys.readouterr()
    assert "fig2 sigma: rms" in loud.err and "wrote fig2" in loud.out
    assert main(["-q", "reproduce", "fig2", "--out", str(tmp_path / "b"),
                 "--horizon", "1"]) == 0
    quiet = capsys.readouterr()
    assert quiet.err == "" and "wrote fig2" in quiet.out


def test_campaign_progress_lines_off_a_terminal(caplog):
    """Off a terminal: a line done/total, rate, ETA on the iictrl logger
    every `every` seconds and at the end; on one without tqdm, a bar."""
    import io
    import logging
    from iictrl.studies.campaign import Progress
    with caplog.at_level(logging.INFO, logger="iictrl"):
        p = Progress(40, "log", every=3600.0)
        for done in (10, 20, 30):
            p.update(done)
        assert caplog.messages == []          # within the interval
        p.update(40)
        p.close()
    assert len(caplog.messages) == 1
    assert caplog.messages[0].startswith("campaign: 40/40 cases, ")
    assert "/s, ETA 0 s" in caplog.messages[0]
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="iictrl"):
        p = Progress(4, "log", every=0.0)
        for done in range(1, 5):
            p.update(done)
    assert [m.split(",")[0] for m in caplog.messages] == [
        f"campaign: {k}/4 cases" for k in range(1, 5)]
    stream = io.StringIO()
    p = Progress(2, "bar", stream=stream)
    p._bar = None                             # the plain bar
    p.update(1)
    p.update(2)
    p.close()
    assert "2/2 cases" in stream.getvalue()
    assert Progress(3, None).update(3) is None


def test_the_program_freezes_its_imports_a_call_from_python_does_not(
        monkeypatch, capsys):
    # `iictrl ...` (argv None: the program itself) moves the objects made
    # by the imports out of the garbage collector's reach, which saves
    # the command their collection at exit; main([...]) called from
    # Python leaves the caller's collector alone
    import gc
    gc.unfreeze()
    assert main(["trim", "--json"]) == 0
    assert gc.get_freeze_count() == 0
    monkeypatch.setattr("sys.argv", ["iictrl", "trim", "--json"])
    try:
        assert main() == 0
        assert gc.get_freeze_count() > 0
    finally:
        gc.unfreeze()
    capsys.readouterr()
