"""The worst-case search over a campaign's box (issue 35): vertices and
extremes first, then differential evolution one batch per generation,
every evaluation stored, a resume that replays; on loops of the tests'
own (a two-state toy whose optimum is inside the box, and the arm)."""

import numpy as np
import pytest

import iictrl
from iictrl.worstcase import Margin, worst_case

import arm_loop


def _settle(t, x, u, p):
    """Two first-order lags settling on the parameters a, b [-]."""
    return np.array([5.0 * (p.a - x[0]), 5.0 * (p.b - x[1]) + 0.0 * u[0]])


def _toy():
    blk = iictrl.fast_nlsys(_settle, None, states=["x", "y"], inputs=["u"],
                            name="toy", params={"a": 0.5, "b": 0.5})
    return iictrl.closed_loop([blk], inputs=["u"], defaults={"u": 0.0})


def _finals(resp):
    return {"x_end": resp.outputs["x"][-1], "y_end": resp.outputs["y"][-1]}


class Bowl:
    """(x_end − 0.3)² + (y_end − 0.7)²: 0 inside the box, at (0.3, 0.7).
    `stop_after` evaluations raise KeyboardInterrupt (an interrupted
    search); the repr is the same, so a resume sees the same search."""

    def __init__(self, stop_after=None):
        self.stop_after, self.calls = stop_after, 0

    def __call__(self, m):
        self.calls += 1
        if self.stop_after is not None and self.calls > self.stop_after:
            raise KeyboardInterrupt
        return (m["x_end"] - 0.3) ** 2 + (m["y_end"] - 0.7) ** 2

    def __repr__(self):
        return "Bowl()"


def _campaign(**kw):
    return iictrl.Campaign(
        _toy(), {"toy.a": (0.0, 1.0), "toy.b": (0.0, 1.0)}, horizon=3.0,
        dt=0.01, metrics=[iictrl.Metric(_finals, names=["x_end", "y_end"])],
        **kw)


def test_vertices_and_extremes_come_first_then_the_optimizer(tmp_path):
    out = worst_case(str(tmp_path / "w.sqlite"), _campaign(), Bowl(), 48,
                     seed=3, popsize=10, backend="numpy", progress=False)
    assert out["phases"] == {"vertices": 4, "extremes": 4, "optimizer": 40}
    assert out["evaluations"] == 48 == len(out["history"])
    with iictrl.CampaignStore(str(tmp_path / "w.sqlite"), mode="r") as st:
        rows = sorted(st.rows(), key=lambda r: r["case"])
    pts = [(r["draw"]["toy.a"], r["draw"]["toy.b"]) for r in rows]
    assert pts[:4] == [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)]
    assert pts[4:8] == [(0.0, 0.5), (1.0, 0.5), (0.5, 0.0), (0.5, 1.0)]
    assert all(0 <= a <= 1 and 0 <= b <= 1 for a, b in pts)
    # the objective is the one written out here, from the stored metrics
    for r, v in zip(rows, out["history"]):
        m = r["metrics"]
        assert v == (m["x_end"] - 0.3) ** 2 + (m["y_end"] - 0.7) ** 2
    # the first points' best is 0.13, at the extremes (0, 0.5) and
    # (0.5, 1): 0.3² + 0.2²; the optimizer goes well inside the box
    assert min(out["history"][:8]) == pytest.approx(0.13, abs=1e-5)
    assert out["worst"][0]["objective"] < 0.01
    assert out["best"] == list(np.minimum.accumulate(out["history"]))
    assert [w["objective"] for w in out["worst"]] == sorted(
        out["history"])[:10]


def test_an_interrupted_search_resumes_to_the_same_result(tmp_path):
    whole = worst_case(str(tmp_path / "a.sqlite"), _campaign(), Bowl(), 38,
                       seed=5, popsize=10, backend="numpy", progress=False)
    part = str(tmp_path / "b.sqlite")
    with pytest.raises(KeyboardInterrupt):
        worst_case(part, _campaign(), Bowl(stop_after=20), 38, seed=5,
                   popsize=10, backend="numpy", progress=False)
    with iictrl.CampaignStore(part, mode="r") as st:
        stored = {r["case"]: r for r in st.rows()}
    assert 8 <= len(stored) < 38
    again = worst_case(part, _campaign(), Bowl(), 38, seed=5, popsize=10,
                       backend="numpy", progress=False, resume=True)
    assert again["history"] == whole["history"]
    assert again["worst"] == whole["worst"]
    with iictrl.CampaignStore(part, mode="r") as st:
        rows = {r["case"]: r for r in st.rows()}
    # the stored evaluations were taken, not run again
    assert all(rows[c]["elapsed"] == stored[c]["elapsed"] for c in stored)
    with pytest.raises(iictrl.StoreError):
        worst_case(part, _campaign(), Bowl(), 38, seed=6, popsize=10,
                   backend="numpy", progress=False, resume=True)


def test_infeasible_cases_are_never_the_worst(tmp_path):
    camp = _campaign(feasible=_left_half)
    out = worst_case(str(tmp_path / "f.sqlite"), camp, Bowl(), 28, seed=0,
                     popsize=10, backend="numpy", progress=False)
    assert out["infeasible"] > 0
    assert all(w["draw"]["toy.a"] < 0.6 for w in out["worst"]
               if w["status"] == "ok")
    assert out["worst"][0]["status"] == "ok"


def _left_half(draw):
    return draw["toy.a"] < 0.6 or "a >= 0.6"


def test_a_lost_loop_is_the_worst_case(tmp_path):
    """On the arm, a tracking margin: at a voltage gain b2 = 0.3 (the
    controller's prior is 4) the loop loses track (its metric's verdict),
    and the case scores `lost`, far below the kept one."""
    camp = iictrl.Campaign(arm_loop.loop, {"arm.b2": (0.3, 6.5)},
                           inputs={"r": 0.8}, horizon=2.0, dt=0.005,
                           metrics=[iictrl.Tracking("q", "x_d", tol=0.02,
                                                    lost=0.05)])
    out = worst_case(str(tmp_path / "arm.sqlite"), camp,
                     Margin("q_err_max_last", 0.02), 2, seed=0,
                     backend="numpy", progress=False)
    # in one dimension the extremes are the vertices: two evaluations
    assert out["phases"] == {"vertices": 2, "extremes": 0, "optimizer": 0}
    worst, kept = out["worst"]
    assert worst["draw"] == {"arm.b2": 0.3} and worst["objective"] == -1e3
    assert worst["status"] == "diverged" and out["lost"] == 1
    assert worst["reason"].startswith("lost track")
    assert kept["status"] == "ok"
    assert kept["objective"] == 0.02 - kept["metrics"]["q_err_max_last"]


def test_bad_searches_are_named(tmp_path):
    path = str(tmp_path / "x.sqlite")
    with pytest.raises(ValueError, match=r"budget must be an integer >= 8"):
        worst_case(path, _campaign(), Bowl(), 5)
    normal = iictrl.Campaign(_toy(), {"toy.a": iictrl.Normal(0.5, 0.1)},
                             horizon=1.0, dt=0.01,
                             metrics=[iictrl.Metric(_finals,
                                                    names=["x_end",
                                                           "y_end"])])
    with pytest.raises(ValueError, match="Uniform range"):
        worst_case(path, normal, Bowl(), 10)
    with pytest.raises(ValueError, match="uncertainty is empty"):
        worst_case(path, iictrl.Campaign(_toy(), horizon=1.0, dt=0.01),
                   Bowl(), 10)
    with pytest.raises(TypeError, match="objective must be"):
        worst_case(path, _campaign(), "q", 10)
    with pytest.raises(ValueError, match="bound must be finite"):
        Margin("q", np.inf)


def test_the_command_line_searches_a_users_loop(tmp_path, capsys):
    import json
    from pathlib import Path

    from iictrl.cli import main
    arm = str(Path(__file__).with_name("arm_loop.py")) + ":loop"
    args = ["worstcase", "--loop", arm, "--box", "arm.b2=0.3:6.5",
            "--input", "r=0.8", "--track", "q:x_d", "--tol", "0.02",
            "--budget", "2", "--horizon", "2", "--dt", "0.005",
            "--backend", "numpy", "--store", str(tmp_path / "w.sqlite")]
    code = main(args + ["--json", "--plot", str(tmp_path / "w.png")])
    assert code == 1                       # a violation was found
    out = json.loads(capsys.readouterr().out)
    worst = out["worst"][0]
    assert worst["draw"] == {"arm.b2": 0.3} and worst["objective"] < 0
    assert worst["objective"] == 0.02 - worst["metrics"]["q_err_max_last"]
    assert (tmp_path / "w.png").stat().st_size > 10000
    # the same store again: refused without --resume, read with it
    assert main(args) == 2
    assert "resume" in capsys.readouterr().err
    assert main(args + ["--resume"]) == 1
    assert f"worst margin {worst['objective']:.6g}" in \
        capsys.readouterr().out


def test_a_margin_of_several_bounds_is_the_smallest_relative_one():
    m = Margin({"V_err_max_last": 1.0, "h_err_max_last": 10.0})
    assert m({"V_err_max_last": 0.5, "h_err_max_last": 9.0}) == \
        pytest.approx(min(0.5 / 1.0, 1.0 / 10.0))
    assert m({"V_err_max_last": 2.0, "h_err_max_last": 1.0}) == -1.0
    assert repr(m) == ("Margin({'V_err_max_last': 1.0, "
                       "'h_err_max_last': 10.0})")
    assert Margin("q", 0.5)({"q": 0.2}) == 0.3
    with pytest.raises(ValueError, match="finite and > 0"):
        Margin({"q": 0.0})
    with pytest.raises(ValueError, match="give Margin"):
        Margin({"q": 1.0}, 2.0)


def test_the_ahv_scenario_box_is_every_drawn_coefficient():
    """An AHV scenario is searched over its ΔC box: every coefficient a
    campaign draws, in ±spread (the canard's left out)."""
    from iictrl.studies.campaign import AHVCampaign, _coefficients
    names, lo, hi = AHVCampaign("ahv-fig5", spread=0.3).box()
    assert names == _coefficients() and len(names) == 20
    assert not any(n.endswith(("_dc", "_dc2")) for n in names)
    np.testing.assert_array_equal(lo, -0.3)
    np.testing.assert_array_equal(hi, 0.3)


def test_the_ahv_search_names_its_design(tmp_path, capsys, monkeypatch):
    """``iictrl worstcase --scenario`` writes the scenario, design, start
    and law into its JSON and its plot's title (the search itself is
    replaced by a recorded result: the plumbing is under test)."""
    import json

    import iictrl.worstcase
    from iictrl.cli import main
    seen = {}

    def fake(store, campaign, objective, budget, seed, **kw):
        seen["design"] = campaign.design
        return {"worst": [{"case": 0, "draw": {"CM_de": -0.4},
                           "status": "ok", "reason": "", "objective": 0.5,
                           "metrics": {}}],
                "history": [0.5], "status": ["ok"], "best": [0.5],
                "evaluations": 1,
                "phases": {"vertices": 1, "extremes": 0, "optimizer": 0},
                "lost": 0, "infeasible": 0, "box": {}}

    monkeypatch.setattr(iictrl.worstcase, "worst_case", fake)
    png = tmp_path / "w.png"
    assert main(["-q", "worstcase", "--scenario", "ahv-fig5", "--design",
                 "paper", "--budget", "100", "--store",
                 str(tmp_path / "w.sqlite"), "--json", "--plot",
                 str(png)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert seen["design"] == "paper"
    assert (out["scenario"], out["design"], out["start"], out["law"]) == \
        ("ahv-fig5", "paper", "truth-trim", "ii-sigma")
    assert png.stat().st_size > 10000


def test_the_worst_case_plot_title_names_what_was_searched():
    import matplotlib
    matplotlib.use("Agg")
    from iictrl.plotting import plot_worst_case
    res = {"worst": [{"case": 0, "draw": {"a": 1.0}, "objective": -0.1}],
           "history": [-0.1], "status": ["ok"],
           "phases": {"vertices": 1, "extremes": 0, "optimizer": 0},
           "lost": 0}
    fig = plot_worst_case(res, title="ahv-fig5, paper design")
    assert fig._suptitle.get_text().startswith(
        "ahv-fig5, paper design: worst-case search: worst -0.1")
