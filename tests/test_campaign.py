"""Monte Carlo campaigns: draws, the SQLite store, resume (issue 6)."""

import concurrent.futures as cf
import json
import sqlite3

import numpy as np
import pytest

from iictrl.campaign import (CampaignStore, draw_uncertainty, run_campaign,
                             summarize)
from iictrl.plants.ahv_params import AHVParameters

HORIZON = 61.0          # the metrics need the last 60 s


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


def test_an_interrupted_campaign_resumes_without_loss_or_duplicates(
        tmp_path):
    full = tmp_path / "full.sqlite"
    part = tmp_path / "part.sqlite"
    ref = run_campaign(str(full), n=3, seed=0, executor=SerialExecutor(),
                       chunk=1, horizon=HORIZON, progress=False)
    assert ref["cases"] == 3
    with pytest.raises(RuntimeError, match="worker lost"):
        run_campaign(str(part), n=3, seed=0,
                     executor=SerialExecutor(fail_at=2), chunk=1,
                     horizon=HORIZON, progress=False)
    con = sqlite3.connect(part)
    assert con.execute("SELECT COUNT(*) FROM cases").fetchone()[0] == 2
    con.close()
    with pytest.raises(ValueError, match="resume"):
        run_campaign(str(part), n=3, seed=0, executor=SerialExecutor(),
                     chunk=1, horizon=HORIZON, progress=False)
    out = run_campaign(str(part), n=3, seed=0, executor=SerialExecutor(),
                       chunk=1, horizon=HORIZON, resume=True,
                       progress=False)
    assert out["ran"] == 1 and out["cases"] == 3
    con = sqlite3.connect(part)
    ids = [r[0] for r in con.execute("SELECT case_id FROM cases")]
    assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    con.close()
    assert sorted(ids) == [0, 1, 2]
    meta = {"scenario": "ahv-fig5", "n": 3, "seed": 0, "spread": 0.4,
            "horizon": HORIZON, "dt": 0.01}
    a, b = CampaignStore(str(full), meta), CampaignStore(str(part), meta)
    for ra, rb in zip(a.rows(), b.rows()):
        assert json.dumps({k: ra[k] for k in ("case", "draw", "status",
                                              "reason", "metrics")}) == \
            json.dumps({k: rb[k] for k in ("case", "draw", "status",
                                           "reason", "metrics")})
    a.close()
    b.close()
    summ = summarize(str(part))
    assert summ["cases"] == 3 and sum(summ["status"].values()) == 3
    assert 0 <= summ["success_rate"] <= 1
    for f in summ["failed"]:
        assert f["reason"]            # every failure says why


def test_a_store_of_another_campaign_or_kind_is_refused(tmp_path):
    meta = {"scenario": "ahv-fig5", "n": 3, "seed": 0, "spread": 0.4,
            "horizon": HORIZON, "dt": 0.01}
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


def test_montecarlo_cli_refuses_to_overwrite(tmp_path, capsys):
    from iictrl.cli import main
    path = tmp_path / "c.sqlite"
    CampaignStore(str(path), {"scenario": "ahv-fig5", "n": 2, "seed": 0,
                              "spread": 0.4, "horizon": HORIZON,
                              "dt": 0.01}).close()
    assert main(["montecarlo", "--n", "3", "--store", str(path),
                 "--horizon", str(HORIZON)]) == 2
    err = capsys.readouterr().err
    assert "another campaign" in err and "Traceback" not in err


def test_dask_executor_gives_the_serial_results(tmp_path):
    """A dask.distributed LocalCluster (through Client.get_executor), with
    the three cases in one batch instead of one per chunk, stores
    identical results: neither the executor nor the chunking changes a
    case."""
    distributed = pytest.importorskip("distributed")
    serial = tmp_path / "serial.sqlite"
    viadask = tmp_path / "dask.sqlite"
    run_campaign(str(serial), n=3, seed=0, executor=SerialExecutor(),
                 chunk=1, horizon=HORIZON, progress=False)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1,
                                  processes=True,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        run_campaign(str(viadask), n=3, seed=0, executor=client, chunk=3,
                     horizon=HORIZON, progress=False)
    meta = {"scenario": "ahv-fig5", "n": 3, "seed": 0, "spread": 0.4,
            "horizon": HORIZON, "dt": 0.01}
    a, b = CampaignStore(str(serial), meta), CampaignStore(str(viadask),
                                                          meta)
    ra = [{k: r[k] for k in ("case", "draw", "status", "reason", "metrics")}
          for r in a.rows()]
    rb = [{k: r[k] for k in ("case", "draw", "status", "reason", "metrics")}
          for r in b.rows()]
    a.close()
    b.close()
    assert len(ra) == 3 and json.dumps(ra) == json.dumps(rb)
    assert {r["status"] for r in ra} == {"ok", "diverged"}


def test_the_noise_scenario_draws_its_noise_per_case():
    """ahv-fig6: the process noise of a case comes from (seed, case), so
    the case gives the same result alone and beside another case."""
    from iictrl.campaign import run_chunk
    alone = run_chunk("ahv-fig6", 0, [2], horizon=HORIZON)
    pair = run_chunk("ahv-fig6", 0, [2, 5], horizon=HORIZON)
    assert json.dumps(alone[0]["metrics"]) == json.dumps(pair[0]["metrics"])
    assert alone[0]["draw"] == draw_uncertainty(0, 2)
    quiet = run_chunk("ahv-fig5", 0, [2], horizon=HORIZON)
    # the same ΔC without noise: the noise changed the outcome
    assert quiet[0]["draw"] == alone[0]["draw"]
    assert (alone[0]["status"], alone[0]["metrics"]) != \
        (quiet[0]["status"], quiet[0]["metrics"])
