"""The campaign store: one writer, exact schema, named failures (issue 13).

Each test reproduces a probe of the hardening review: concurrent writers
and creators, crafted files, read-only media, a full disk.
"""

import json
import os
import sqlite3
import subprocess
import sys
import textwrap
import time

import pytest

from iictrl.studies.campaign import (METRICS, case_draw, design_fingerprint,
                                     summarize)
from iictrl.cli import main
from iictrl.studies.store import CampaignStore, StoreError, StoreLockedError

HORIZON = 61.0
META = {"scenario": "ahv-fig5", "n": 2, "seed": 0, "spread": 0.4,
        "horizon": HORIZON, "dt": 0.01, "start": "truth-trim",
        "design": "default", "settings": design_fingerprint("default")}
ARGS = ["montecarlo", "--n", "2", "--seed", "0", "--horizon", str(HORIZON)]


def _finished(path):
    """A store holding every case of META (rows made up: this tests the
    store, not the simulation)."""
    with CampaignStore(str(path), META) as st:
        st.write([dict(case=k, draw=case_draw("ahv-fig5", 0, k), status="ok",
                       reason="", metrics=dict.fromkeys(METRICS, 0.5),
                       elapsed=1.0) for k in range(2)])


def test_a_second_writer_is_refused_naming_the_holder(tmp_path, capsys):
    path = tmp_path / "s.sqlite"
    holder = subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(f"""
            import sys, time
            from iictrl.studies.store import CampaignStore
            st = CampaignStore({str(path)!r}, {META!r})
            print("ready", flush=True)
            sys.stdin.read()
        """)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "ready"
        with pytest.raises(StoreLockedError, match=f"pid {holder.pid}") as e:
            CampaignStore(str(path), META)
        assert e.value.pid == holder.pid
        t0 = time.perf_counter()
        assert main(ARGS + ["--store", str(path)]) == 2
        assert time.perf_counter() - t0 < 30          # refused, not run
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and str(path) in err
        assert f"pid {holder.pid}" in err and "in use" in err
    finally:
        holder.communicate("", timeout=30)
    CampaignStore(str(path), META).close()         # free again


def test_concurrent_creation_is_race_free(tmp_path):
    """Three processes create the same 30 stores at once: each attempt
    either gets the store or is told who holds it; nothing else."""
    script = textwrap.dedent(f"""
        import json, sys
        from iictrl.studies.store import CampaignStore, StoreLockedError
        out = []
        for i in range(30):
            try:
                CampaignStore({str(tmp_path)!r} + f"/c{{i}}.sqlite",
                              {META!r}).close()
                out.append("ok")
            except StoreLockedError:
                out.append("locked")
            except Exception as exc:
                out.append(f"{{type(exc).__name__}}: {{exc}}")
        print(json.dumps(out))
    """)
    procs = [subprocess.Popen([sys.executable, "-c", script],
                              stdout=subprocess.PIPE, text=True)
             for _ in range(3)]
    results = [json.loads(p.communicate(timeout=120)[0]) for p in procs]
    outcomes = {o for r in results for o in r}
    assert outcomes <= {"ok", "locked"}, outcomes
    for i in range(30):
        with CampaignStore(str(tmp_path / f"c{i}.sqlite"), mode="r") as st:
            assert st.meta == META and st.rows() == []
    umask = os.umask(0o022)
    os.umask(umask)
    assert os.stat(tmp_path / "c0.sqlite").st_mode & 0o777 == 0o666 & ~umask


@pytest.mark.parametrize("extra", [
    "CREATE TRIGGER hide AFTER INSERT ON cases BEGIN DELETE FROM cases "
    "WHERE status = 'diverged'; END",
    "CREATE VIEW v AS SELECT * FROM cases",
    "CREATE TABLE other (x)",
    "CREATE INDEX by_status ON cases (status)",
])
def test_crafted_stores_are_refused_untouched(tmp_path, extra):
    path = tmp_path / "s.sqlite"
    CampaignStore(str(path), META).close()
    con = sqlite3.connect(path)
    con.execute(extra)
    con.commit()
    con.close()
    before = path.read_bytes()
    with pytest.raises(StoreError, match="not an iictrl campaign store"):
        CampaignStore(str(path), META)
    with pytest.raises(StoreError, match="not an iictrl campaign store"):
        summarize(str(path))
    assert path.read_bytes() == before


def test_a_foreign_database_is_not_switched_to_wal(tmp_path, capsys):
    path = tmp_path / "foreign.sqlite"
    con = sqlite3.connect(path)
    con.execute("CREATE TABLE cases (id INTEGER, x TEXT)")
    con.commit()
    con.close()
    before = path.read_bytes()
    assert before[18:20] == b"\x01\x01"            # rollback journal
    assert main(ARGS + ["--store", str(path)]) == 2
    assert "not an iictrl campaign store" in capsys.readouterr().err
    assert path.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["foreign.sqlite"]


def _immutable(path, on):
    res = subprocess.run(["chattr", "+i" if on else "-i", str(path)],
                         capture_output=True)
    return res.returncode == 0


@pytest.fixture
def immutable_store(tmp_path):
    path = tmp_path / "done.sqlite"
    _finished(path)
    if not _immutable(path, True):
        pytest.skip("chattr +i is not available here")
    yield path
    _immutable(path, False)


def test_a_finished_store_on_a_read_only_medium_can_be_read(
        immutable_store, capsys):
    out = summarize(str(immutable_store))
    assert out["cases"] == 2 and out["status"] == {"ok": 2}
    assert main(ARGS + ["--store", str(immutable_store), "--resume",
                        "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["cases"] == 2 and got["ran"] == 0


def test_a_read_only_store_is_refused_before_computing(tmp_path, capsys):
    path = tmp_path / "part.sqlite"
    with CampaignStore(str(path), META) as st:
        st.write([dict(case=0, draw=case_draw("ahv-fig5", 0, 0),
                       status="ok", reason="",
                       metrics=dict.fromkeys(METRICS, 0.5), elapsed=1.0)])
    if not _immutable(path, True):
        pytest.skip("chattr +i is not available here")
    try:
        t0 = time.perf_counter()
        assert main(ARGS + ["--store", str(path), "--resume"]) == 2
        assert time.perf_counter() - t0 < 30
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "read-only" in err
        assert str(path) in err
    finally:
        _immutable(path, False)


def test_a_full_disk_is_named_and_loses_nothing_stored(tmp_path):
    path = tmp_path / "s.sqlite"
    st = CampaignStore(str(path), META)
    row = dict(case=0, draw={"x": 1.0}, status="ok", reason="",
               metrics={"m": "x" * 100}, elapsed=1.0)
    st.write([row])
    pages = st.con.execute("PRAGMA page_count").fetchone()[0]
    st.con.execute(f"PRAGMA max_page_count = {pages}")   # SQLITE_FULL next
    big = dict(row, case=1, metrics={"m": "x" * 100000})
    with pytest.raises(StoreError, match="disk is full"):
        st.write([big])
    st.close()
    with CampaignStore(str(path), mode="r") as ro:
        assert [r["case"] for r in ro.rows()] == [0]


class _RowsExecutor:
    """Returns made-up rows for every chunk (tests the campaign loop and
    the store, not the simulation)."""

    def submit(self, fn, scenario, seed, cases, *args):
        import concurrent.futures as cf
        fut = cf.Future()
        fut.set_result([dict(case=c, draw=case_draw(scenario, seed, c),
                             status="ok", reason="",
                             metrics=dict.fromkeys(METRICS, 0.5),
                             elapsed=0.0) for c in cases])
        return fut


def test_a_disk_full_mid_campaign_stops_and_says_what_is_kept(
        tmp_path, monkeypatch):
    from iictrl.studies import campaign
    real = CampaignStore.write
    calls = []

    def fill_after_first(self, rows):
        calls.append(len(rows))
        if len(calls) == 2:
            pages = self.con.execute("PRAGMA page_count").fetchone()[0]
            self.con.execute(f"PRAGMA max_page_count = {pages}")
            rows = [dict(r, reason="x" * 200000) for r in rows]
        return real(self, rows)
    monkeypatch.setattr(CampaignStore, "write", fill_after_first)
    path = tmp_path / "full.sqlite"
    with pytest.raises(StoreError, match=r"the disk is full.*; 1 of 3 cases "
                                         r"are stored: fix the cause, then "
                                         r"resume with --resume"):
        campaign.run_campaign(str(path), n=3, seed=0, chunk=1,
                              executor=_RowsExecutor(), horizon=HORIZON,
                              progress=False)
    with CampaignStore(str(path), mode="r") as st:
        assert [r["case"] for r in st.rows()] == [0]


def test_a_full_disk_at_creation_is_named_and_leaves_no_file(
        tmp_path, monkeypatch):
    import iictrl.store as store
    real = sqlite3.connect

    def full(*args, **kwargs):
        con = real(*args, **kwargs)
        con.execute("PRAGMA max_page_count = 1")
        return con
    monkeypatch.setattr(store.sqlite3, "connect", full)
    path = tmp_path / "new.sqlite"
    with pytest.raises(StoreError, match="cannot be created: the disk is "
                                         "full"):
        CampaignStore(str(path), META)
    assert os.listdir(tmp_path) == []


def lost_store(path, meta=META):
    """A finished store of `meta` whose every case diverged (rows made
    up: this tests the store and the exit code, not the simulation)."""
    with CampaignStore(str(path), meta) as st:
        st.write([dict(case=k, draw=case_draw(meta["scenario"], meta["seed"],
                                              k),
                       status="diverged", reason="lost",
                       metrics={"t_fail": 1.0}, elapsed=1.0)
                  for k in range(meta["n"])])
    return path


def test_a_campaign_with_no_case_kept_exits_3(tmp_path, capsys):
    path = lost_store(tmp_path / "lost.sqlite")
    assert main(ARGS + ["--store", str(path), "--resume"]) == 3
    captured = capsys.readouterr()
    assert "success rate 0.000" in captured.out
    assert captured.err == "exit 3: no case kept the loop\n"


def test_resume_of_a_missing_store_is_refused(tmp_path, capsys):
    path = tmp_path / "typo.sqlite"
    assert main(ARGS + ["--store", str(path), "--resume"]) == 2
    assert "nothing to resume" in capsys.readouterr().err
    assert not path.exists()


@pytest.mark.parametrize("argv, match", [
    (["--n", "10000000000"], "cases need about"),
    (["--workers", "64"], "CPU count"),
    (["--scheduler", "tcp://x:1"], "--scheduler needs --executor dask"),
])
def test_campaign_arguments_are_checked_before_the_store(tmp_path, capsys,
                                                         argv, match):
    path = tmp_path / "s.sqlite"
    args = ["montecarlo", "--seed", "0", "--horizon", str(HORIZON),
            "--store", str(path)]
    if "--n" not in argv:
        args += ["--n", "2"]
    assert main(args + argv) == 2
    assert match in capsys.readouterr().err
    assert not path.exists()
