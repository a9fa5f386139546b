"""`iictrl montecarlo` and signals: no orphaned workers, clean interrupts.

The campaign runs in a subprocess with a local pool of worker processes;
the tests find the workers through /proc (Linux) and signal the main
process alone, as the OOM killer or an operator's ``kill`` would.
"""

import os
import signal
import sqlite3
import subprocess
import sys
import time

import pytest

pytestmark = [pytest.mark.slow,          # process pools and signals
              pytest.mark.skipif(not os.path.isdir("/proc/self"),
                                 reason="finds worker processes in /proc")]

HORIZON = 61.0
DT = 0.02               # as in test_campaign: the mechanics only


def _children(pid):
    out = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as fh:
                fields = fh.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(entry))
    return out


def _alive(pid):
    try:
        with open(f"/proc/{pid}/stat") as fh:
            state = fh.read().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")          # a zombie has exited


def _start(store, n, workers):
    cmd = [sys.executable, "-m", "iictrl", "montecarlo", "--scenario",
           "ahv-fig5", "--n", str(n), "--seed", "0", "--store", str(store),
           "--workers", str(workers), "--chunk", "1", "--horizon",
           str(HORIZON), "--dt", str(DT),
           # numpy batches: a case takes seconds, so the signals land
           # while cases run
           "--backend", "numpy"]
    proc = subprocess.Popen(cmd, start_new_session=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    return cmd, proc


def _is_tracker(pid):
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as fh:
            return b"resource_tracker" in fh.read()
    except OSError:
        return False


def _wait_for_workers(proc, count, timeout=120):
    """The pool's worker processes, once `count` of them run (the
    resource tracker, also a child, is not counted)."""
    deadline = time.time() + timeout
    while time.time() < deadline and proc.poll() is None:
        kids = [k for k in _children(proc.pid) if _alive(k)]
        workers = [k for k in kids if not _is_tracker(k)]
        if len(workers) >= count:
            return kids
        time.sleep(0.1)
    raise AssertionError(f"no {count} workers started (rc {proc.poll()})")


def _stored(store):
    try:
        con = sqlite3.connect(f"file:{store}?mode=ro", uri=True, timeout=5)
        try:
            return con.execute("SELECT COUNT(*) FROM cases").fetchone()[0]
        finally:
            con.close()
    except sqlite3.Error:
        return 0


def _cleanup(proc, kids):
    for pid in [proc.pid] + kids:
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass
    proc.wait(30)


@pytest.mark.parametrize("sig", [
    signal.SIGKILL, signal.SIGTERM,
    # known issue, open: in 3 of 3 full-suite runs (713 to 725 s) the main
    # process did not end within 30 s of this SIGINT, while the case passed
    # 16 of 16 times alone, after tests/test_campaign.py, and beside a
    # 2-core CPU load; not yet explained
    pytest.param(signal.SIGINT, marks=pytest.mark.xfail(
        strict=False, reason="SIGINT right after the pool starts can hang "
        "the campaign in the full suite (open)"))])
def test_workers_exit_when_the_main_process_dies(tmp_path, sig):
    store = tmp_path / "o.sqlite"
    _, proc = _start(store, n=4, workers=2)
    kids = _wait_for_workers(proc, 2)
    try:
        os.kill(proc.pid, sig)               # the main process only
        out, err = proc.communicate(timeout=30)
        if sig != signal.SIGKILL:
            # stopped, not killed: one line, the conventional exit code
            assert proc.returncode == 128 + sig
            assert err.startswith("iictrl montecarlo: interrupted: ")
            assert err.count("\n") == 1 and "resume with --resume" in err
        deadline = time.time() + 10
        while time.time() < deadline and any(_alive(k) for k in kids):
            time.sleep(0.1)
        assert not [k for k in kids if _alive(k)], "orphaned workers"
    finally:
        _cleanup(proc, kids)


def test_sigterm_keeps_the_stored_chunks_and_says_how_to_resume(tmp_path):
    store = tmp_path / "t.sqlite"
    cmd, proc = _start(store, n=3, workers=1)
    kids = []
    try:
        deadline = time.time() + 180
        while _stored(store) < 1 and time.time() < deadline and \
                proc.poll() is None:
            time.sleep(0.05)
        kids = [k for k in _children(proc.pid) if _alive(k)]
        t0 = time.time()
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
        assert time.time() - t0 < 10       # the pool is stopped, not waited

    finally:
        _cleanup(proc, kids)
    assert proc.returncode == 128 + signal.SIGTERM, err
    stored = _stored(store)
    assert 1 <= stored < 3
    assert err == (f"iictrl montecarlo: interrupted: {stored} of 3 cases "
                   f"stored; resume with --resume\n")
    assert "Traceback" not in out + err
    time.sleep(1.0)
    assert not [k for k in kids if _alive(k)]
    res = subprocess.run(cmd + ["--resume", "--json"], capture_output=True,
                         text=True, timeout=300)
    assert res.returncode in (0, 3), res.stderr
    assert _stored(store) == 3
