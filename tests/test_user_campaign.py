"""Campaigns of any loop (issue 34): uncertainty over named block
parameters, campaign metrics, the store and resume, the command line.

The loop is the tests' own arm (tests/arm_loop.py: three steps, four
unknown parameters, written from the tutorial and public names only),
not the MDS or the AHV.
"""

import concurrent.futures as cf
import json
import pickle
import sqlite3
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import iictrl
from iictrl import Normal, Peak, TimeAtLimits, Tracking, Uncertainty, Uniform
from iictrl.cli import main
from iictrl.montecarlo import Campaign, run_campaign, summarize

import arm_loop
from test_campaign import _KILL_AFTER_FIRST_CHUNK

ARM = str(Path(__file__).with_name("arm_loop.py")) + ":loop"
BOX = {"arm.a1": (2.0, 6.0), "arm.a2": (0.2, 0.8), "arm.b1": (1.4, 2.6),
       "arm.b2": (3.5, 6.5)}
# a short horizon and a 5 ms step keep the numpy batches cheap; the
# fastest block (the actuator, 100 1/s) has |λ|·dt = 0.5
FAST = dict(horizon=4.0, dt=0.005)


class Serial(cf.Executor):
    """Runs each chunk at submit, in this process."""

    def submit(self, fn, *args, **kwargs):
        fut = cf.Future()
        fut.set_result(fn(*args, **kwargs))
        return fut


def _campaign(**kw):
    args = dict(uncertainty=BOX, inputs={"r": 0.8},
                metrics=[Tracking("q", "x_d", tol=0.01), Peak("u_c"),
                         TimeAtLimits()], **FAST)
    args.update(kw)
    return Campaign(arm_loop.loop, **args)


def _rows(path):
    with iictrl.CampaignStore(str(path), mode="r") as st:
        return [{k: r[k] for k in ("case", "draw", "status", "reason",
                                   "metrics")} for r in st.rows()]


# -- uncertainty ----------------------------------------------------------

def test_a_box_draws_each_case_from_its_own_generator():
    box = Uncertainty(BOX)
    d = box.draw(7, 3)
    assert list(d) == list(BOX)
    rng = np.random.default_rng([7, 3])
    # one double per parameter, in order: the same numbers as numpy's
    # vector draw over the box (the AHV ΔC box's draw)
    lo = np.array([b[0] for b in BOX.values()])
    hi = np.array([b[1] for b in BOX.values()])
    assert list(d.values()) == list(rng.uniform(lo, hi))
    assert box.draw(7, 3) == d and box.draw(7, 4) != d
    for name, (a, b) in BOX.items():
        assert a <= d[name] <= b


def test_a_normal_parameter_and_the_box_errors():
    u = Uncertainty({"arm.a1": Normal(4.0, 0.5), "arm.b2": Uniform(4, 4)})
    d = u.draw(0, 0)
    rng = np.random.default_rng([0, 0])
    assert d["arm.a1"] == rng.normal(4.0, 0.5) and d["arm.b2"] == 4.0
    with pytest.raises(ValueError, match="low must be <= high"):
        Uniform(2.0, 1.0)
    with pytest.raises(ValueError, match="std must be >= 0"):
        Normal(0.0, -1.0)
    with pytest.raises(ValueError, match="'block.param'"):
        Uncertainty({"a1": (0, 1)})
    with pytest.raises(TypeError, match="Uniform, a Normal"):
        Uncertainty({"arm.a1": 3.0})
    with pytest.raises(ValueError, match="seed must be an integer >= 0"):
        u.draw(-1, 0)
    loop = arm_loop.loop()
    with pytest.raises(ValueError, match="no block 'robot'"):
        Uncertainty({"robot.a1": (0, 1)}).check_loop(loop)
    with pytest.raises(ValueError, match="no parameter 'mass'"):
        Uncertainty({"arm.mass": (0, 1)}).check_loop(loop)


# -- campaign metrics -----------------------------------------------------

class _Resp:
    """A run with named outputs (what a metric reads)."""

    def __init__(self, t, **outputs):
        self.time = np.asarray(t, float)
        self.outputs = {k: np.asarray(v, float) for k, v in outputs.items()}


def test_tracking_and_peak_against_the_definitions():
    t = np.linspace(0, 10, 101)
    y, r = np.sin(t), 0.5 * np.ones_like(t)
    loop = arm_loop.loop()
    m = Tracking("q", "x_d", window=2.0, tol=0.3).bind(loop, 10.0)
    got = m(_Resp(t, q=y, x_d=r))
    e = y - r
    last = np.abs(e[t >= 8.0]).max()
    assert got == {"q_err_rms": np.sqrt(np.mean(e ** 2)),
                   "q_err_max_last": last, "q_tracks": float(last <= 0.3)}
    # the window defaults to the last fifth of the horizon
    assert Tracking("q", "x_d").bind(loop, 10.0).window == 2.0
    p = Peak("u_c").bind(loop, 10.0)(_Resp(t, u_c=y - 0.2))
    assert p == {"u_c_max": (y - 0.2).max(), "u_c_min": (y - 0.2).min(),
                 "u_c_abs_max": np.abs(y - 0.2).max()}
    with pytest.raises(ValueError, match="not outputs of the loop"):
        Tracking("q", "q_ref").bind(loop, 10.0)
    with pytest.raises(ValueError, match="window must be <= the horizon"):
        Tracking("q", "x_d", window=20.0).bind(loop, 10.0)


def test_time_at_limits_counts_each_sample_for_its_interval():
    loop = arm_loop.loop()
    m = TimeAtLimits("w_filter").bind(loop, 1.0)
    assert m.names == ("w_c_at_magnitude_s", "w_c_at_rate_s")
    # the w filter: [-3, 3], rate 30, ω_n/(2ζ) = 20
    t = np.array([0.0, 0.1, 0.3, 0.6, 1.0])
    w_cd = np.array([0.0, 4.0, 2.0, 2.0, -5.0])
    w_c = np.array([0.0, 0.0, 0.0, 1.9, 0.0])
    got = m(_Resp(t, w_cd=w_cd, w_c=w_c))
    # magnitude: the sample at 0.1 (to 0.3) and the last (no interval);
    # rate: |20·(2 − 0)| = 40 > 30 at 0.3 (to 0.6); at 0.6, 20·0.1 = 2
    assert got == {"w_c_at_magnitude_s": pytest.approx(0.2),
                   "w_c_at_rate_s": pytest.approx(0.3)}
    with pytest.raises(ValueError, match="not command filters"):
        TimeAtLimits("arm").bind(loop, 1.0)


# -- the campaign ---------------------------------------------------------

def test_a_case_is_the_batch_run_of_its_draw(tmp_path):
    """A stored case's metrics are those of simulate_batch of its drawn
    parameters, however the cases are chunked."""
    camp = _campaign()
    a = run_campaign(str(tmp_path / "a.sqlite"), camp, 6, seed=3,
                     executor=Serial(), chunk=4, progress=False,
                     backend="numpy")
    b = run_campaign(str(tmp_path / "b.sqlite"), camp, 6, seed=3,
                     executor=Serial(), chunk=3, progress=False,
                     backend="numpy")
    assert a["status"] == b["status"] == {"ok": 6}
    ra, rb = _rows(tmp_path / "a.sqlite"), _rows(tmp_path / "b.sqlite")
    assert json.dumps(ra) == json.dumps(rb)
    draw = Uncertainty(BOX).draw(3, 5)
    assert ra[5]["draw"] == draw
    loop = arm_loop.loop()
    T = np.arange(0, 4.0 + 1e-9, camp.grid)
    res = iictrl.simulate_batch(
        iictrl.compile_system(loop), T, {"r": 0.8}, n=1, dt=0.005,
        params={"arm": {k.split(".")[1]: [v] for k, v in draw.items()}})
    want = Tracking("q", "x_d", tol=0.01).bind(loop, 4.0)(res.response(0))
    for k, v in want.items():
        assert ra[5]["metrics"][k] == v
    # the summary's share is over the simulated cases
    share = np.mean([r["metrics"]["q_tracks"] for r in ra])
    assert a["tracking"]["q:x_d"] == {"tol": 0.01, "window": 0.8,
                                      "share": share}
    assert set(a["percentiles"]) == set(camp.metric_names)


def test_infeasible_draws_random_inputs_and_guards(tmp_path):
    def noise(T, rng):
        return 0.8 + 0.01 * rng.standard_normal(len(T))
    camp = _campaign(inputs={"r": noise}, feasible=_light_arm)
    out = run_campaign(str(tmp_path / "c.sqlite"), camp, 8, seed=1,
                       executor=Serial(), progress=False, backend="numpy")
    rows = _rows(tmp_path / "c.sqlite")
    heavy = [r for r in rows if r["draw"]["arm.a1"] >= 4.0]
    assert heavy and all(r["status"] == "infeasible" and
                         r["reason"] == "a1 >= 4" for r in heavy)
    assert out["infeasible"] == len(heavy)
    assert out["feasible"] == 8 - len(heavy)
    # the noise of case k comes from default_rng([seed, k, 1])
    T = np.arange(0, 4.0 + 1e-9, camp.grid)
    U = camp.case_inputs(camp.setup("numpy"), 1, [2, 5])
    assert np.array_equal(U["r"][1], noise(T, np.random.default_rng(
        [1, 5, 1])))


def _light_arm(draw):
    return True if draw["arm.a1"] < 4.0 else "a1 >= 4"


def test_a_diverged_case_keeps_its_time_or_why_it_lost_track(tmp_path):
    # the voltage acts against the controller's sign assumption: one case
    # is stopped by a guard, the other held by the saturated filters
    # far from the reference, which Tracking(lost=) calls diverged
    camp = _campaign(uncertainty={"arm.b2": (-6.5, -3.5)},
                     metrics=[Tracking("q", "x_d", lost=0.5)])
    out = run_campaign(str(tmp_path / "d.sqlite"), camp, 2, seed=0,
                       executor=Serial(), progress=False, backend="numpy")
    rows = _rows(tmp_path / "d.sqlite")
    assert out["status"] == {"diverged": 2} and out["success_rate"] == 0
    guard, lost = sorted(rows, key=lambda r: np.isnan(r["metrics"][
        "t_fail"]))
    assert 0 < guard["metrics"]["t_fail"] <= 4.0 and guard["reason"]
    assert lost["reason"].startswith("lost track: final-window max |q - "
                                     "x_d|")
    assert lost["metrics"]["q_err_max_last"] > 0.5


def test_a_campaign_pickles_and_names_bad_input():
    camp = _campaign()
    again = pickle.loads(pickle.dumps(camp))
    assert again.identity() == camp.identity()
    assert again.draw(0, 1) == camp.draw(0, 1)
    loop = arm_loop.loop()
    with pytest.raises(ValueError, match="'u' is not an input"):
        Campaign(loop, inputs={"u": 1.0})
    with pytest.raises(ValueError, match="horizon"):
        Campaign(loop, horizon=-1.0)
    with pytest.raises(ValueError, match="dt"):
        Campaign(loop, horizon=1.0, dt=2.0)
    with pytest.raises(ValueError, match="given twice"):
        Campaign(loop, metrics=[Peak("q"), Peak("q")])
    with pytest.raises(TypeError, match="closed_loop"):
        Campaign(lambda: 3)
    with pytest.raises(ValueError, match="x0 must be"):
        Campaign(loop, x0=[0.0, 1.0])
    with pytest.raises(TypeError, match="iictrl.Campaign"):
        run_campaign("x.sqlite", "ahv-fig5", 3)


def test_a_campaign_that_cannot_reach_the_workers_is_refused(tmp_path):
    """A builder the worker processes cannot unpickle (a lambda here, a
    function defined in exec'd code in the tutorial's first draft) made
    every case a 'worker error' row: now it is refused up front, naming
    the cause, and nothing is written."""
    path = tmp_path / "p.sqlite"
    camp = Campaign(lambda: arm_loop.loop(), uncertainty=BOX,
                    inputs={"r": 0.8}, metrics=[Peak("q")], **FAST)
    with pytest.raises(TypeError, match=r"campaign must pickle.*lambda"):
        run_campaign(str(path), camp, 2, workers=1, progress=False,
                     backend="numpy")
    assert not path.exists() or path.stat().st_size == 0
    with cf.ProcessPoolExecutor(1) as ex, \
            pytest.raises(TypeError, match="campaign must pickle"):
        run_campaign(str(path), camp, 2, executor=ex, progress=False,
                     backend="numpy")
    # an in-process executor needs no pickling: the same campaign runs
    out = run_campaign(str(path), camp, 2, executor=Serial(),
                       progress=False, backend="numpy")
    assert out["status"] == {"ok": 2}


def test_a_store_of_another_loop_or_of_the_ahv_is_refused(tmp_path):
    path = str(tmp_path / "e.sqlite")
    run_campaign(path, _campaign(metrics=[Peak("q")]), 2,
                 executor=Serial(), progress=False, backend="numpy")
    other = Campaign(lambda: arm_loop.loop(k=(5.0, 6.0, 10.0)),
                     uncertainty=BOX, inputs={"r": 0.8},
                     metrics=[Peak("q")], **FAST)
    with pytest.raises(iictrl.StoreError, match=r"differs in \['loop'\]"):
        run_campaign(path, other, 2, executor=Serial(), progress=False,
                     backend="numpy", resume=True)
    # the studies' summary reads a Campaign's store through this one
    from iictrl.studies.campaign import summarize as ahv_summary
    assert ahv_summary(path)["status"] == summarize(path)["status"]


# -- the command line: a user's multi-step plant, end to end ---------------

@pytest.mark.slow
def test_a_users_plant_from_the_command_line(tmp_path, capsys):
    """The issue's acceptance: the arm (not the MDS or the AHV) runs a
    64-case campaign from the command line into a store, is killed after
    its first chunk and resumed to the bytes of the uninterrupted run,
    reports its tracking share in JSON, and gets margins at its plant
    input from ``iictrl margins --loop``."""
    import signal
    args = ["montecarlo", "--loop", ARM, "--box", "arm.a1=2:6", "--box",
            "arm.a2=0.2:0.8", "--box", "arm.b1=1.4:2.6", "--box",
            "arm.b2=3.5:6.5", "--input", "r=0.8", "--track", "q:x_d",
            "--tol", "0.01", "--n", "64", "--chunk", "8", "--workers", "1",
            "--horizon", "6", "--dt", "0.005", "--backend", "numba"]
    ref = tmp_path / "ref.sqlite"
    assert main(args + ["--store", str(ref), "--json"]) == 0
    want = json.loads(capsys.readouterr().out)
    store = tmp_path / "k.sqlite"
    killed = subprocess.run(
        [sys.executable, "-c", _KILL_AFTER_FIRST_CHUNK, *args, "--store",
         str(store)], start_new_session=True, stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL, timeout=600)
    assert killed.returncode == -signal.SIGKILL
    con = sqlite3.connect(f"file:{store}?mode=ro", uri=True)
    assert con.execute("SELECT COUNT(*) FROM cases").fetchone()[0] == 8
    con.close()
    res = subprocess.run([sys.executable, "-m", "iictrl", *args, "--store",
                          str(store), "--resume", "--json"],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    got = json.loads(res.stdout)
    assert got["ran"] == 56 and got["cases"] == 64
    con = sqlite3.connect(store)
    assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    con.close()
    assert json.dumps(_rows(store)) == json.dumps(_rows(ref))
    share = got["tracking"]["q:x_d"]
    assert share == want["tracking"]["q:x_d"]
    assert share["tol"] == 0.01 and 0.0 <= share["share"] <= 1.0
    ok = [r for r in _rows(store) if r["status"] == "ok"]
    assert share["share"] == sum(r["metrics"]["q_err_max_last"] <= 0.01
                                 for r in ok) / 64
    # margins at the plant input, at the settled point of a 6 s run
    assert main(["margins", "--loop", ARM, "--cut", "arm.v", "--input",
                 "r=0.8", "--at", "6", "--json"]) == 0
    m = json.loads(capsys.readouterr().out)["margins"]["arm.v"]
    assert m["closed_loop_stable"] is True
    assert 0 < m["phase_margin"] < 180 and m["disk_margin"] > 0


@pytest.mark.parametrize("argv,message", [
    (["--box", "arm.a1=2"], "--box must be BLOCK.PARAM=LO:HI"),
    (["--box", "arm.a1=6:2"], "need finite LO <= HI"),
    (["--box", "arm.mass=1:2"], "no parameter 'mass'"),
    (["--track", "q"], "--track must be OUTPUT:REFERENCE"),
    (["--track", "q:q_ref"], "not outputs of the loop"),
    (["--tol", "0.1"], "--tol needs at least one --track"),
    (["--law", "ii-pure"], "options of the AHV scenarios"),
    (["--input", "r=x"], "not a number"),
    (["--input", "u=1"], "NAME one of ['r']"),
], ids=["box-form", "box-order", "box-name", "track-form", "track-name",
        "tol-alone", "ahv-option", "input", "input-name"])
def test_montecarlo_loop_errors_are_one_line(tmp_path, capsys, argv,
                                             message):
    code = main(["montecarlo", "--loop", ARM, "--n", "2", "--input",
                 "r=0.8", "--store", str(tmp_path / "s.sqlite")] + argv)
    err = capsys.readouterr().err
    assert code == 2 and message in err, err
    assert not (tmp_path / "s.sqlite").exists()


def test_loop_options_need_a_loop(tmp_path, capsys):
    assert main(["montecarlo", "--box", "arm.a1=1:2", "--n", "2",
                 "--store", str(tmp_path / "s.sqlite")]) == 2
    assert "need --loop" in capsys.readouterr().err


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_a_long_batch_reports_its_progress(caplog, backend):
    """simulate_batch(progress=True) draws a bar; the default logs a line
    only for a long call (here every 0 s, so each step shows)."""
    import io
    import logging
    from iictrl import _progress
    loop = iictrl.compile_system(arm_loop.loop(), backend=backend)
    T = np.linspace(0, 0.5, 11)
    stream = io.StringIO()
    real = _progress.Progress.__init__

    def fast(self, *args, **kwargs):
        real(self, *args, **kwargs)
        self.every, self.stream = 0.0, stream
        self._bar = None                 # the plain bar, into `stream`
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(_progress.Progress, "__init__", fast)
        with caplog.at_level(logging.INFO, logger="iictrl"):
            iictrl.simulate_batch(loop, T, {"r": 0.8}, n=3, dt=0.005,
                                  threads=1)
        unit = "cases" if backend == "numba" else "samples"
        total = 3 if backend == "numba" else 10
        lines = [m for m in caplog.messages
                 if m.startswith("simulate_batch:")]
        assert lines and lines[-1].startswith(
            f"simulate_batch: {total}/{total} {unit}")
        caplog.clear()
        iictrl.simulate_batch(loop, T, {"r": 0.8}, n=3, dt=0.005,
                              threads=1, progress=True)
        assert f"{total}/{total} {unit}" in stream.getvalue()
        iictrl.simulate_batch(loop, T, {"r": 0.8}, n=3, dt=0.005,
                              threads=1, progress=False)
    assert not [m for m in caplog.messages if m.startswith("simulate_batch")]
    with pytest.raises(ValueError, match="progress must be None, True or"):
        iictrl.simulate_batch(loop, T, {"r": 0.8}, n=3, progress="yes")
