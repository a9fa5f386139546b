"""Hostile and unlucky inputs, round two (issue 33): sizes and step counts
before allocation, crafted stores, the lock file, the dask path, the
notebook executor and the command line's smaller edges.

Each test is a probe of the second hostile review; it failed on the code
before the fix. CLI errors are one line naming the argument (exit 2, no
traceback) and leave nothing behind.
"""

import os

import numpy as np
import pytest

import iictrl
from iictrl.cli import main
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
              "design": "default"}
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
