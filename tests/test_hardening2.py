"""Hostile and unlucky inputs, round two (issue 33): sizes and step counts
before allocation, crafted stores, the lock file, the dask path, the
notebook executor and the command line's smaller edges.

Each test is a probe of the second hostile review; it failed on the code
before the fix. CLI errors are one line naming the argument (exit 2, no
traceback) and leave nothing behind.
"""

import json
import os

import numpy as np
import pytest

import iictrl
from iictrl.cli import main
from iictrl.studies.campaign import design_fingerprint
from iictrl.studies.mds import mds_closed_loop


def _one_line_error(capsys, command):
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    assert err.startswith(f"iictrl {command}: error:"), err
    return err


# -- sizes and step counts before allocation ---------------------------------
@pytest.mark.parametrize("argv", [
    ["montecarlo", "--horizon", "1e9", "--n", "4", "--store", "s.sqlite"],
    ["montecarlo", "--horizon", "1e8", "--n", "4", "--store", "s.sqlite"],
    ["montecarlo", "--horizon", "1e9", "--n", "4", "--store", "s.sqlite",
     "--executor", "dask", "--workers", "1"],
    ["compare", "--study", "ahv", "--horizon", "1e9", "--n", "4"],
    ["faults", "--horizon", "1e9"],
], ids=["montecarlo-1e9", "montecarlo-1e8", "montecarlo-dask", "compare",
        "faults"])
def test_long_horizons_are_refused_before_allocation(tmp_path, monkeypatch,
                                                     capsys, argv):
    """The time grid of a campaign (and of compare, faults) was allocated
    before any size check: a MemoryError traceback (149 GiB)."""
    import tracemalloc
    monkeypatch.chdir(tmp_path)
    tracemalloc.start()
    try:
        assert main(argv) == 2
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    err = _one_line_error(capsys, argv[0])
    assert "horizon = 1e+0" in err and "memory" in err
    assert peak < 200e6                      # nothing large allocated
    assert list(tmp_path.iterdir()) == []


@pytest.fixture(scope="module")
def mds_compiled():
    from iictrl.backends.compiled import compile_system
    return {b: compile_system(mds_closed_loop("sigma"), backend=b)
            for b in (["numpy", "numba"] if
                      iictrl.backends.fused.numba_available() else
                      ["numpy"])}


@pytest.mark.parametrize("dt", [1e-22, 1e-19, 1e-300, 5e-324])
@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_a_tiny_rk4_step_is_refused_not_rounded(mds_compiled, backend, dt):
    """numba: ceil(span/dt) overflowed int64 and max(1, ...) made 1e-22 one
    step per interval (a silently wrong result); numpy at 1e-300 and numba
    at 1e-19 hung."""
    if backend not in mds_compiled:
        pytest.skip("numba is not installed")
    T = np.linspace(0, 1, 11)
    with pytest.raises(ValueError, match=r"dt = .* RK4 steps per case.*at "
                                         r"most 1e\+09"):
        iictrl.simulate_batch(mds_compiled[backend], T, {"r": 1.0}, n=2,
                              dt=dt)


def test_the_step_bound_is_the_total_over_the_run(mds_compiled):
    """Just under the bound runs; the count is of the whole run (a run of
    many intervals, each well under it, is refused in all)."""
    from iictrl import _limits
    T = np.linspace(0, 10, 11)
    steps = _limits.rk4_steps(T, 1e-3)
    assert steps.dtype == np.int64 and (steps == 1000).all()
    T = np.linspace(0, 1e4, 10 ** 4 + 1)
    with pytest.raises(ValueError, match="1e\\+10 RK4 steps"):
        _limits.rk4_steps(T, 1e-6)


@pytest.mark.parametrize("max_step", [1e-300, 0.0, -1.0, float("nan")])
def test_simulate_refuses_a_max_step_that_cannot_finish(max_step):
    loop = mds_closed_loop("sigma")
    with pytest.raises(ValueError, match="max_step"):
        iictrl.simulate(loop, np.linspace(0, 1, 11), {"r": 1.0},
                        max_step=max_step)


def test_batch_outputs_too_large_are_refused_before_allocation(
        mds_compiled):
    T = np.linspace(0, 1, 10 ** 6)
    with pytest.raises(ValueError, match=r"simulate_batch: 100000 case\(s\)"
                                         r" x 1000000 samples"):
        iictrl.simulate_batch(mds_compiled["numpy"], T, {"r": 1.0},
                              n=10 ** 5)


# -- crafted stores -----------------------------------------------------------
STORE_META = {"scenario": "ahv-fig5", "n": 4, "seed": 0, "spread": 0.4,
              "horizon": 61.0, "dt": 0.01, "start": "truth-trim",
              "design": "default",
              "settings": design_fingerprint("default")}
STORE_ARGS = ["montecarlo", "--n", "4", "--seed", "0", "--horizon", "61"]


def _good_rows():
    from iictrl.studies.campaign import METRICS, case_draw
    return [dict(case=k, draw=case_draw("ahv-fig5", 0, k), status="ok",
                 reason="", metrics=dict.fromkeys(METRICS, 0.5),
                 elapsed=1.0) for k in range(4)]


def _store(path, edit=None):
    """A finished store of STORE_META, then `edit` (SQL) applied to it
    as a hostile user would."""
    import sqlite3
    from iictrl.studies.store import CampaignStore
    with CampaignStore(str(path), STORE_META) as st:
        st.write(_good_rows())
    if edit:
        con = sqlite3.connect(path)
        with con:
            con.execute(*edit)
        con.close()
    return path


CRAFTED = [
    (("UPDATE meta SET value = ? WHERE key = 'spread'",
      ("[" * 100000 + "]" * 100000,)), "meta 'spread' is nested more than"),
    (("UPDATE cases SET metrics = '{}' WHERE case_id = 2",),
     "case row 2: a case of status 'ok' lacks the metrics"),
    (("UPDATE cases SET case_id = 99 WHERE case_id = 3",),
     "case row 99: case id 99 is not in [0, 4)"),
    (("UPDATE cases SET case_id = -1 WHERE case_id = 3",),
     "case row -1: case id -1 is not in [0, 4)"),
    (("UPDATE cases SET status = 'great' WHERE case_id = 1",),
     "case row 1: status 'great' is not one of"),
    (("UPDATE cases SET draw = 'x' WHERE case_id = 0",),
     "case row 0: draw is not valid JSON"),
    (("UPDATE cases SET draw = '{\"CL_alpha\": 1}' WHERE case_id = 0",),
     "case row 0: draw has the names ['CL_alpha'], expected"),
    (("UPDATE cases SET metrics = ? WHERE case_id = 0",
      ('{"V_err_rms": "big"}',)), "case row 0: a case of status 'ok' lacks"),
    (("UPDATE cases SET metrics = replace(metrics, '\"h_err_rms\": 0.5', "
      "'\"h_err_rms\": Infinity') WHERE case_id = 0",),
     "metric 'h_err_rms' is inf"),
    (("UPDATE cases SET draw = ? WHERE case_id = 1",
      ("[" * 50 + "]" * 50,)), "case row 1: draw is nested more than"),
]


@pytest.mark.parametrize("edit,message", CRAFTED,
                         ids=[f"crafted{i}" for i in range(len(CRAFTED))])
@pytest.mark.parametrize("how", ["resume", "summarize"])
def test_a_crafted_store_row_is_one_error_naming_store_and_row(
        tmp_path, capsys, edit, message, how):
    """A RecursionError traceback (deep meta), KeyError 'V_err_rms' in
    summarize, extra ids and an unknown status accepted (5 cases for
    --n 4), 'Expecting value' without the store's name."""
    from iictrl.studies.campaign import summarize
    from iictrl.studies.store import StoreError
    path = _store(tmp_path / "s.sqlite", edit)
    before = path.read_bytes()
    if how == "summarize":
        with pytest.raises(StoreError) as info:
            summarize(str(path))
        err = str(info.value)
    else:
        assert main(STORE_ARGS + ["--store", str(path), "--resume"]) == 2
        err = _one_line_error(capsys, "montecarlo")
    assert message in err and str(path) in err, err
    assert path.read_bytes() == before               # never written


def test_a_lock_file_hard_linked_to_another_file_is_not_written(tmp_path,
                                                                capsys):
    """O_NOFOLLOW stops symlinks, not hard links: the victim's content was
    replaced by the pid."""
    victim = tmp_path / "victim.txt"
    victim.write_text("keep me")
    store = tmp_path / "s.sqlite"
    os.link(victim, str(store) + ".lock")
    assert main(STORE_ARGS + ["--store", str(store)]) == 2
    err = _one_line_error(capsys, "montecarlo")
    assert "lock file" in err and "2 links" in err
    assert victim.read_text() == "keep me"
    assert not store.exists()


def test_a_fifo_lock_file_is_named(tmp_path, capsys):
    """'[Errno 22] Invalid argument' before."""
    store = tmp_path / "s.sqlite"
    os.mkfifo(str(store) + ".lock")
    assert main(STORE_ARGS + ["--store", str(store)]) == 2
    err = _one_line_error(capsys, "montecarlo")
    assert "lock file" in err and "not a regular file" in err


def test_a_refused_wal_mode_file_gets_no_wal_and_shm_beside_it(tmp_path,
                                                               capsys):
    import sqlite3
    path = tmp_path / "foreign.sqlite"
    con = sqlite3.connect(path)
    con.execute("PRAGMA journal_mode=WAL")
    con.execute("CREATE TABLE t (x)")
    con.close()
    names = sorted(os.listdir(tmp_path))
    assert main(STORE_ARGS + ["--store", str(path), "--resume"]) == 2
    assert "not an iictrl campaign store" in _one_line_error(capsys,
                                                             "montecarlo")
    assert sorted(os.listdir(tmp_path)) == names


# -- the dask path ---------------------------------------------------------
@pytest.fixture
def no_cluster(monkeypatch):
    """Fails the test if a LocalCluster or Client is started."""
    distributed = pytest.importorskip("dask.distributed")

    def refuse(*a, **k):
        raise AssertionError("a dask cluster was started")
    monkeypatch.setattr(distributed, "LocalCluster", refuse)
    monkeypatch.setattr(distributed, "Client", refuse)


@pytest.mark.parametrize("extra,message", [
    (["--workers", str((os.cpu_count() or 1) + 4)],
     "workers must be <= the CPU count"),
    (["--workers", "1", "--horizon", "30"], "horizon must be > 60 s"),
    (["--workers", "1", "--horizon", "1e9"], "memory"),
    (["--workers", "1", "--resume"], "nothing to resume"),
])
def test_the_dask_path_validates_before_starting_a_cluster(
        tmp_path, monkeypatch, capsys, no_cluster, extra, message):
    """--workers 6 on 2 CPUs started 6 dask workers; an invalid --horizon
    started the cluster before the refusal."""
    monkeypatch.chdir(tmp_path)
    argv = ["montecarlo", "--n", "4", "--store", "s.sqlite", "--executor",
            "dask"] + extra
    assert main(argv) == 2
    assert message in _one_line_error(capsys, "montecarlo")
    assert list(tmp_path.iterdir()) == []


# -- the command line's smaller edges ---------------------------------------
def test_exit_3_with_json_still_says_why_on_stderr(tmp_path, capsys):
    from test_store import lost_store
    path = lost_store(tmp_path / "lost.sqlite", STORE_META)
    assert main(STORE_ARGS + ["--store", str(path), "--resume",
                              "--json"]) == 3
    out = capsys.readouterr()
    assert json.loads(out.out)["cases"] == 4
    assert out.err.strip() == "exit 3: no case kept the loop"


def test_an_unwritable_out_folder_is_refused_before_the_run(
        tmp_path, monkeypatch, capsys):
    import subprocess
    import iictrl.studies.reproduce as rep
    out = tmp_path / "out"
    out.mkdir()
    if os.getuid() == 0:
        if subprocess.run(["chattr", "+i", str(out)],
                          capture_output=True).returncode:
            pytest.skip("root, and chattr +i is not available here")
    else:
        os.chmod(out, 0o500)

    def never(*a, **k):
        raise AssertionError("the simulation ran")
    monkeypatch.setattr(rep, "reproduce_mds", never)
    try:
        assert main(["reproduce", "fig2", "--out", str(out)]) == 2
    finally:
        subprocess.run(["chattr", "-i", str(out)], capture_output=True)
        os.chmod(out, 0o700)
    err = _one_line_error(capsys, "reproduce")
    assert "--out" in err and "cannot be written" in err


def test_a_folder_named_like_a_parameter_file_is_named(tmp_path, capsys):
    """'[Errno 21] Is a directory: 3' (a file descriptor) before."""
    (tmp_path / "x.json").mkdir()
    assert main(["trim", "--params", str(tmp_path / "x.json")]) == 2
    err = _one_line_error(capsys, "trim")
    assert "is a folder, not a regular file" in err and "x.json" in err


@pytest.mark.parametrize("text,message", [
    ("9" * 5000, "a 5000-digit number"),
    (str(2 ** 63), "got 9223372036854775808"),
    ("-1", "in [0, 2**63 - 1], got -1"),
])
def test_a_huge_seed_is_out_of_range_not_not_an_integer(capsys, text,
                                                        message):
    with pytest.raises(SystemExit) as info:
        main(["montecarlo", "--n", "4", "--store", "s.sqlite", "--seed",
              text])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert "not an integer" not in err and message in err


@pytest.mark.parametrize("delay", [0.2, 0.8, 2.0])
def test_ctrl_c_at_any_point_gives_one_line_and_exit_130(delay):
    """During the 3-5 s import phase a KeyboardInterrupt traceback was
    printed."""
    import shutil
    import signal
    import subprocess
    import sys
    import time
    exe = shutil.which("iictrl", path=os.path.dirname(sys.executable))
    if exe is None:
        pytest.skip("the iictrl console script is not installed")
    proc = subprocess.Popen([exe, "-q", "faults"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    time.sleep(delay)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert "Traceback" not in err, err
    assert proc.returncode == 130, (proc.returncode, err)
    assert err.strip().endswith("interrupted"), err


@pytest.mark.parametrize("value", ["nan", "0", "-5", "inf", "x"])
def test_the_notebook_executor_validates_its_timeout(value, capsys):
    """nan gave a traitlets traceback; 0 and -5 were taken as 'no
    timeout'."""
    import importlib.util
    import pathlib
    path = pathlib.Path(__file__).parent.parent / "notebooks" / "execute.py"
    spec = importlib.util.spec_from_file_location("nb_execute", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    with pytest.raises(SystemExit) as info:
        mod.main(["--timeout", value, "01_mds"])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert "--timeout" in err and "Traceback" not in err


@pytest.mark.parametrize("ret,message", [
    ("None", "returned None; it must return 1 values"),
    ("'ab'", "returned str 'ab', not 1 numbers"),
    ("np.zeros(3)", "returned 3 values, expected 1"),
])
def test_a_user_kernel_returning_the_wrong_thing_is_named(ret, message):
    """A kernel returning None was called 'not finite' on the numpy
    path."""
    ns = {"np": np}
    exec(f"def f(t, x, u, p):\n    return {ret}\n", ns)
    blk = iictrl.fast_nlsys(ns["f"], None, states=1, inputs=1, outputs=1,
                            name="mine")
    with pytest.raises(ValueError, match=message):
        iictrl.simulate(blk, np.linspace(0, 1, 3), np.zeros(3), [0.0])


@pytest.mark.parametrize("ret,message", [
    ("None", "update kernel returned None; it must return 1 values"),
    ("'ab'", "update kernel returned str 'ab', not 1 numbers"),
    ("np.zeros(3)", "update kernel returned 3 values, expected 1"),
])
def test_a_user_kernel_returning_the_wrong_thing_is_named_on_numba(
        ret, message):
    """numba's own typing message (None), 'cannot assign slice of shape
    (1,) from input of shape (3,)' and the tracer's internal NotTraceable
    (text) before."""
    pytest.importorskip("numba")
    ns = {"np": np}
    exec(f"def f(t, x, u, p):\n    return {ret}\n", ns)
    blk = iictrl.fast_nlsys(ns["f"], None, states=1, inputs=1, outputs=1,
                            name="mine")
    loop = iictrl.closed_loop([blk], inputs=["u[0]"])
    with pytest.raises(ValueError, match="block 'mine' " + message):
        iictrl.compile_system(loop, backend="numba")


def test_a_loop_of_one_block_without_connections_builds():
    """closed_loop([block], inputs=[...]) gave python-control's IndexError
    (an empty connection list is its 'one connection' [[]])."""
    blk = iictrl.fast_nlsys(lambda t, x, u, p: -x + u, None, states=1,
                            inputs=1, outputs=1, name="lag")
    loop = iictrl.closed_loop([blk], inputs=["u[0]"])
    resp = iictrl.simulate(loop, np.linspace(0, 1, 11), np.ones(11), [0.0])
    assert resp.states[0, -1] == pytest.approx(1 - np.exp(-1), rel=1e-3)
