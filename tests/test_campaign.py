"""Monte Carlo campaigns: draws, the SQLite store, resume (issue 6)."""

import concurrent.futures as cf
import importlib.util
import json
import sqlite3

import numpy as np
import pytest

from iictrl.studies.campaign import (METRICS, CampaignStore, StoreError,
                                    draw_uncertainty, run_campaign,
                                    summarize, design_fingerprint)
from iictrl.plants.ahv_params import AHVParameters

HORIZON = 61.0          # the metrics need the last 60 s
# The mechanics (resume, executors, timeouts) do not need the 10 ms
# step of the campaigns: 20 ms halves the cost and keeps |λ|·dt = 2
# (< 2.5, the RK4 check) for the fastest block, the δe filter.
DT = 0.02


class SerialExecutor(cf.Executor):
    """Runs each chunk at submit; optionally fails at the k-th submit
    (an interrupted campaign)."""

    def __init__(self, fail_at=None):
        self.calls, self.fail_at = 0, fail_at

    def submit(self, fn, *args, **kwargs):
        self.calls += 1
        fut = cf.Future()
        if self.calls == self.fail_at:
            fut.set_exception(RuntimeError("worker lost"))
        else:
            fut.set_result(fn(*args, **kwargs))
        return fut


class ThreadsExecutor(cf.Executor):
    """Records the CPUs each chunk is given (the last argument of
    run_chunk) and returns made-up rows: tests the campaign loop only."""

    def __init__(self):
        self.threads = []

    def submit(self, fn, campaign, seed, cases, *args):
        self.threads.append(args[-1])
        fut = cf.Future()
        fut.set_result([dict(case=c, draw=campaign.draw(seed, c),
                             status="ok", reason="",
                             metrics=dict.fromkeys(METRICS, 0.5),
                             elapsed=0.0) for c in cases])
        return fut


@pytest.mark.parametrize("n, chunks, threads", [(8, 1, 4), (32, 2, 2)])
def test_the_cpus_are_shared_among_the_chunks_in_flight(
        tmp_path, monkeypatch, n, chunks, threads):
    # 4 CPUs, 2 workers: 8 cases make one chunk (the smallest chunk is 8
    # cases), which gets every CPU; 32 cases make two, which share them
    import iictrl.studies.campaign as campaign
    monkeypatch.setattr(campaign.os, "cpu_count", lambda: 4)
    ex = ThreadsExecutor()
    campaign.run_campaign(str(tmp_path / "c.sqlite"), n=n, seed=0,
                          workers=2, executor=ex, horizon=HORIZON, dt=DT,
                          progress=False)
    assert ex.threads == [threads] * chunks


META = {"scenario": "ahv-fig5", "n": 3, "seed": 0, "spread": 0.4,
        "horizon": HORIZON, "dt": DT, "start": "truth-trim",
        "design": "default", "settings": design_fingerprint("default")}


#: The slow mechanics tests (resume, a killed command, a hanging worker,
#: dask) run on the numba batch path: the same campaign code, 40 s a test
#: less than numpy batches; the numpy path's own campaign is checked
#: against numba's in test_the_numba_batch_path_gives_the_numpy_paths_
#: campaign (default tier).
FAST = {"backend": "numba"}
FAST_META = dict(META, **FAST)


def _rows(path, meta=META):
    st = CampaignStore(str(path), meta)
    try:
        return [{k: r[k] for k in ("case", "draw", "status", "reason",
                                   "metrics")} for r in st.rows()]
    finally:
        st.close()


def _reference(factory, name, **kw):
    """An uninterrupted campaign of 3 cases, one per chunk, run in this
    process (seed 0, each case from its own trim: case 0 is infeasible)."""
    path = factory.mktemp("ref") / name
    out = run_campaign(str(path), n=3, seed=0, executor=SerialExecutor(),
                       chunk=1, horizon=HORIZON, dt=DT, progress=False, **kw)
    assert out["cases"] == 3
    return path


@pytest.fixture(scope="module")
def serial_store(tmp_path_factory):
    """The reference on the numpy batch path."""
    return _reference(tmp_path_factory, "full.sqlite", backend="numpy")


@pytest.fixture(scope="module")
def numba_store(tmp_path_factory):
    """The same reference on the numba batch path (:data:`FAST`)."""
    return _reference(tmp_path_factory, "fast.sqlite", **FAST)


def test_draws_are_per_case_uniform_and_reproducible():
    a = draw_uncertainty(3, 7)
    assert a == draw_uncertainty(3, 7)
    assert a != draw_uncertainty(3, 8) and a != draw_uncertainty(4, 7)
    names = AHVParameters.coefficient_names()
    assert set(a) == {n for n in names if "_dc" not in n}
    vals = np.array([list(draw_uncertainty(0, k).values())
                     for k in range(300)])
    assert vals.min() >= -0.4 and vals.max() <= 0.4
    # uniform on [-0.4, 0.4]: mean 0, variance 0.8²/12
    assert abs(vals.mean()) < 0.01
    assert vals.var() == pytest.approx(0.8 ** 2 / 12, rel=0.05)
    with pytest.raises(ValueError, match="spread must be in"):
        draw_uncertainty(0, 0, spread=1.0)


@pytest.mark.slow
def test_an_interrupted_campaign_resumes_without_loss_or_duplicates(
        tmp_path, numba_store):
    full = numba_store
    part = tmp_path / "part.sqlite"
    # a worker that raises: its case is recorded as failed, with the
    # reason, and the campaign goes on
    first = run_campaign(str(part), n=3, seed=0,
                         executor=SerialExecutor(fail_at=2), chunk=1,
                         horizon=HORIZON, dt=DT, progress=False, **FAST)
    assert first["cases"] == 3 and first["status"].get("failed") == 1
    (bad,) = [f for f in first["failed"] if f["status"] == "failed"]
    assert bad["reason"] == "worker error: RuntimeError: worker lost"
    assert bad["draw"] == draw_uncertainty(0, bad["case"])
    with pytest.raises(ValueError, match="resume"):
        run_campaign(str(part), n=3, seed=0, executor=SerialExecutor(),
                     chunk=1, horizon=HORIZON, dt=DT, progress=False,
                     **FAST)
    out = run_campaign(str(part), n=3, seed=0, executor=SerialExecutor(),
                       chunk=1, horizon=HORIZON, dt=DT, resume=True,
                       progress=False, **FAST)
    assert out["ran"] == 1 and out["cases"] == 3
    con = sqlite3.connect(part)
    ids = [r[0] for r in con.execute("SELECT case_id FROM cases")]
    assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    con.close()
    assert sorted(ids) == [0, 1, 2]
    assert json.dumps(_rows(full, FAST_META)) == \
        json.dumps(_rows(part, FAST_META))
    summ = summarize(str(part))
    assert summ["cases"] == 3 and sum(summ["status"].values()) == 3
    assert 0 <= summ["success_rate"] <= 1
    for f in summ["failed"]:
        assert f["reason"]            # every failure says why


def test_a_store_of_another_campaign_or_kind_is_refused(tmp_path):
    meta = {"scenario": "ahv-fig5", "n": 3, "seed": 0, "spread": 0.4,
            "horizon": HORIZON, "dt": DT, "start": "truth-trim"}
    path = tmp_path / "s.sqlite"
    CampaignStore(str(path), meta).close()
    with pytest.raises(ValueError, match=r"another campaign .*\['seed'\]"):
        CampaignStore(str(path), {**meta, "seed": 1})
    foreign = tmp_path / "foreign.sqlite"
    con = sqlite3.connect(foreign)
    con.execute("CREATE TABLE cases (id INTEGER, x TEXT)")
    con.commit()
    con.close()
    with pytest.raises(ValueError, match="not an iictrl campaign store"):
        CampaignStore(str(foreign), meta)
    junk = tmp_path / "junk.sqlite"
    junk.write_bytes(b"not a database at all" * 100)
    with pytest.raises(ValueError, match="not an iictrl campaign store"):
        CampaignStore(str(junk), meta)
    assert junk.read_bytes() == b"not a database at all" * 100


def test_a_store_of_the_earlier_default_design_is_not_resumed(tmp_path):
    """Stores made before the speed integral recorded no design for the
    default; the default changed, so such a store is refused (naming
    'design') instead of being resumed with the new default."""
    meta = {"scenario": "ahv-fig5", "n": 2, "seed": 0, "spread": 0.4,
            "horizon": HORIZON, "dt": DT, "start": "truth-trim"}
    path = tmp_path / "old.sqlite"
    CampaignStore(str(path), meta).close()
    with pytest.raises(ValueError,
                       match=r"another campaign .*\['design', 'settings'\]"):
        run_campaign(str(path), n=2, seed=0, horizon=HORIZON, dt=DT,
                     resume=True, workers=1)


def test_a_store_of_a_changed_design_is_not_resumed(tmp_path):
    """The store records the design's settings by fingerprint: a store of
    the default made before 0.2's one-authority change (its 'settings'
    missing, or another fingerprint) is refused, naming 'settings'; the
    fingerprint follows every field of the settings."""
    import dataclasses
    import hashlib
    import json
    from iictrl.margins import jsonable
    from iictrl.studies import ahv as study
    meta = {"scenario": "ahv-fig5", "n": 2, "seed": 0, "spread": 0.4,
            "horizon": HORIZON, "dt": DT, "start": "truth-trim",
            "design": "default"}
    path = tmp_path / "before.sqlite"
    CampaignStore(str(path), meta).close()
    with pytest.raises(ValueError, match=r"another campaign .*\['settings'\]"):
        run_campaign(str(path), n=2, seed=0, horizon=HORIZON, dt=DT,
                     resume=True, workers=1)
    text = json.dumps(jsonable(dataclasses.asdict(study.AHVSettings())),
                      sort_keys=True)
    assert design_fingerprint("default") == \
        hashlib.sha256(text.encode()).hexdigest()[:16]
    assert design_fingerprint("paper") != design_fingerprint("default")


def test_montecarlo_cli_refuses_to_overwrite(tmp_path, capsys):
    from iictrl.cli import main
    path = tmp_path / "c.sqlite"
    CampaignStore(str(path), {"scenario": "ahv-fig5", "n": 2, "seed": 0,
                              "spread": 0.4, "horizon": HORIZON,
                              "dt": 0.01, "start": "truth-trim"}).close()
    assert main(["montecarlo", "--n", "3", "--store", str(path),
                 "--horizon", str(HORIZON), "--dt", str(DT)]) == 2
    err = capsys.readouterr().err
    assert "another campaign" in err and "Traceback" not in err


@pytest.mark.slow
def test_dask_executor_gives_the_serial_results(tmp_path, numba_store):
    """A dask.distributed LocalCluster (through Client.get_executor), with
    the three cases in one batch instead of one per chunk, stores
    bit-identical results (floats compared through their JSON repr):
    neither the executor nor the chunking changes a case."""
    distributed = pytest.importorskip("distributed")
    viadask = tmp_path / "dask.sqlite"
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1,
                                  processes=True,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        run_campaign(str(viadask), n=3, seed=0, executor=client, chunk=3,
                     horizon=HORIZON, dt=DT, progress=False, **FAST)
    ra, rb = _rows(numba_store, FAST_META), _rows(viadask, FAST_META)
    assert len(ra) == 3 and json.dumps(ra) == json.dumps(rb)
    # seed 0, from each vehicle's trim: case 0 needs φ = 1.85 > 1.2 to trim
    assert ra[0]["status"] == "infeasible" and "phi" in ra[0]["reason"]
    assert {r["status"] for r in ra[1:]} <= {"ok", "diverged"}


#: `iictrl montecarlo` with one change: right after the first chunk is
#: committed to the store, the process SIGKILLs its own process group
#: (itself and its pool workers). The kill point is then deterministic: one
#: case stored, the others running or queued.
_KILL_AFTER_FIRST_CHUNK = """
import os, signal, sys
from iictrl import store
_write = store.CampaignStore.write
def write(self, rows):
    _write(self, rows)
    os.killpg(os.getpgid(0), signal.SIGKILL)
store.CampaignStore.write = write
from iictrl.cli import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.slow
def test_a_killed_campaign_resumes_to_the_uninterrupted_result(
        tmp_path, numba_store):
    """`iictrl montecarlo` in a subprocess (local process pool), SIGKILLed
    with its workers right after the first case is committed, then resumed
    by the plain command: exactly N cases, no duplicates, SQLite's
    integrity check passes, and every case is bit-identical to the
    uninterrupted serial run (so also across executors: process pool
    here, serial in the reference)."""
    import signal
    import subprocess
    import sys
    store = tmp_path / "k.sqlite"
    args = ["montecarlo", "--scenario", "ahv-fig5", "--n", "3", "--seed",
            "0", "--store", str(store), "--workers", "1", "--chunk", "1",
            "--horizon", str(HORIZON), "--dt", str(DT), "--backend",
            FAST["backend"]]
    killed = subprocess.run(
        [sys.executable, "-c", _KILL_AFTER_FIRST_CHUNK, *args],
        start_new_session=True, stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL, timeout=300)
    assert killed.returncode == -signal.SIGKILL
    con = sqlite3.connect(f"file:{store}?mode=ro", uri=True)
    killed_at = con.execute("SELECT COUNT(*) FROM cases").fetchone()[0]
    con.close()
    assert killed_at == 1
    res = subprocess.run([sys.executable, "-m", "iictrl", *args,
                          "--resume"], capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stderr
    con = sqlite3.connect(store)
    ids = [r[0] for r in con.execute("SELECT case_id FROM cases")]
    assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    con.close()
    assert sorted(ids) == [0, 1, 2]
    assert json.dumps(_rows(store, FAST_META)) == \
        json.dumps(_rows(numba_store, FAST_META))


@pytest.mark.slow
def test_the_noise_scenario_draws_its_noise_per_case():
    """ahv-fig6: the process noise of a case comes from (seed, case), so
    the case gives the same result alone and beside another case (on the
    numba batches when numba is there: the draw is the campaign's, not the
    backend's, and the numpy batches run it 10 times slower)."""
    from iictrl.studies.campaign import run_chunk
    kw = {"backend": "numba"} if importlib.util.find_spec("numba") else {}
    alone = run_chunk("ahv-fig6", 0, [2], horizon=HORIZON, dt=DT, **kw)
    pair = run_chunk("ahv-fig6", 0, [2, 5], horizon=HORIZON, dt=DT, **kw)
    assert json.dumps(alone[0]["metrics"]) == json.dumps(pair[0]["metrics"])
    assert alone[0]["draw"] == draw_uncertainty(0, 2)
    quiet = run_chunk("ahv-fig5", 0, [2], horizon=HORIZON, dt=DT, **kw)
    # the same ΔC without noise: the noise changed the outcome
    assert quiet[0]["draw"] == alone[0]["draw"]
    assert (alone[0]["status"], alone[0]["metrics"]) != \
        (quiet[0]["status"], quiet[0]["metrics"])


class HangingExecutor(SerialExecutor):
    """A worker that never answers for the k-th chunk."""

    def submit(self, fn, *args, **kwargs):
        if self.calls + 1 == self.fail_at:
            self.calls += 1
            return cf.Future()            # never completes
        return super().submit(fn, *args, **kwargs)


@pytest.mark.slow
def test_a_hanging_worker_times_out_and_the_campaign_goes_on(tmp_path):
    """Chunk 2 of 3 never returns: after the timeout its case is recorded
    as failed with the reason, the other two finish; resume retries it."""
    path = str(tmp_path / "h.sqlite")
    out = run_campaign(path, n=3, seed=0, executor=HangingExecutor(fail_at=2),
                       chunk=1, horizon=HORIZON, dt=DT, progress=False,
                       timeout=3.0, workers=1, **FAST)
    assert out["cases"] == 3 and out["status"].get("failed") == 1
    (bad,) = [f for f in out["failed"] if f["status"] == "failed"]
    assert bad["case"] == 1 and bad["reason"].startswith("timeout:")
    again = run_campaign(path, n=3, seed=0, executor=SerialExecutor(),
                         chunk=1, horizon=HORIZON, dt=DT, progress=False,
                         resume=True, **FAST)
    assert again["ran"] == 1 and "failed" not in again["status"]
    with pytest.raises(ValueError, match="timeout must be > 0"):
        run_campaign(str(tmp_path / "x.sqlite"), n=1, timeout=0.0)


def test_the_pool_of_a_timed_out_chunk_is_replaced(tmp_path):
    """With the default process pool, a chunk slower than the timeout (a
    5 s case against 0.5 s) is recorded as failed, its worker process
    stopped, and the next chunk runs on a new pool and times out too:
    the campaign returns instead of waiting."""
    import time
    t0 = time.perf_counter()
    out = run_campaign(str(tmp_path / "p.sqlite"), n=2, seed=1, chunk=1,
                       workers=1, horizon=HORIZON, dt=DT, progress=False,
                       timeout=0.5, backend="numpy")
    assert time.perf_counter() - t0 < 30
    assert out["status"] == {"failed": 2}
    assert all(f["reason"].startswith("timeout:") for f in out["failed"])


def test_the_numba_batch_path_gives_the_numpy_paths_campaign(
        tmp_path, serial_store):
    """backend='numba' (each case in compiled code): the same cases, the
    same statuses and reasons, every metric within 1e-9 relative of the
    numpy path's; the store records the backend, so a numba store is not
    resumed on the numpy path."""
    pytest.importorskip("numba")
    path = tmp_path / "numba.sqlite"
    run_campaign(str(path), n=3, seed=0, executor=SerialExecutor(), chunk=3,
                 horizon=HORIZON, dt=DT, progress=False, backend="numba")
    rows = _rows(path, FAST_META)
    ref = _rows(serial_store)
    assert [(r["case"], r["status"]) for r in rows] == \
        [(r["case"], r["status"]) for r in ref]
    assert sum(r["status"] == "ok" for r in rows) >= 1
    for a, b in zip(rows, ref):
        assert a["draw"] == b["draw"] and set(a["metrics"]) == \
            set(b["metrics"])
        for key, val in b["metrics"].items():
            assert a["metrics"][key] == pytest.approx(val, rel=1e-9,
                                                      abs=1e-12), key
    with pytest.raises(ValueError, match="backend"):
        run_campaign(str(path), n=3, seed=0, executor=SerialExecutor(),
                     chunk=3, horizon=HORIZON, dt=DT, progress=False,
                     resume=True, backend="numpy")
    # the default ('auto') resumes a store on the backend it records
    out = run_campaign(str(path), n=3, seed=0, executor=SerialExecutor(),
                       chunk=3, horizon=HORIZON, dt=DT, progress=False,
                       resume=True)
    assert out["ran"] == 0 and out["meta"]["backend"] == "numba"
    with pytest.raises(ValueError, match="backend must be"):
        run_campaign(str(tmp_path / "x.sqlite"), n=3, backend="jax",
                     horizon=HORIZON, dt=DT)


def test_the_default_backend_is_numba_where_the_loop_compiles(tmp_path,
                                                              caplog):
    """backend='auto' (the default): a new store runs on numba when numba
    is there and the scenario's loop compiles on it; a scenario with a
    block numba cannot run (the stuck elevator's actuator) runs on numpy,
    with the reason logged; an existing store keeps its own backend (one
    without the key is numpy's)."""
    import logging
    from iictrl.studies.campaign import _campaign_backend
    from iictrl.backends.fused import numba_available
    new = str(tmp_path / "new.sqlite")
    want = "numba" if numba_available() else "numpy"
    assert _campaign_backend("auto", new, "ahv-fig5", HORIZON, "ii-sigma",
                             "default") == want
    assert _campaign_backend("numpy", new, "ahv-fig5", HORIZON, "ii-sigma",
                             "default") == "numpy"
    with caplog.at_level(logging.INFO, logger="iictrl"):
        assert _campaign_backend("auto", new, "ahv-elevator-stuck", HORIZON,
                                 "ii-sigma", "default") == "numpy"
    assert "the campaign runs on the numpy batch path" in caplog.text
    old = tmp_path / "old.sqlite"
    CampaignStore(str(old), META).close()
    assert _campaign_backend("auto", str(old), "ahv-fig5", HORIZON,
                             "ii-sigma", "default") == "numpy"
    junk = tmp_path / "junk.sqlite"
    junk.write_text("not a store")
    with pytest.raises(StoreError):
        _campaign_backend("auto", str(junk), "ahv-fig5", HORIZON,
                          "ii-sigma", "default")
