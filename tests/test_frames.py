"""pandas views (iictrl.to_dataframe): stores, margin tables, comparisons."""

import builtins

import numpy as np
import pytest
import control as ct

import iictrl
from iictrl.studies.store import CampaignStore

pd = pytest.importorskip("pandas")


def test_a_store_gives_one_row_per_case_with_dotted_columns(tmp_path):
    meta = {"scenario": "ahv-fig5", "seed": 0, "n": 2}
    with CampaignStore(str(tmp_path / "c.sqlite"), meta) as st:
        st.write([dict(case=0, draw={"CL_alpha": 0.1}, status="ok",
                       reason="", metrics={"V_err_max_last": 0.5},
                       elapsed=1.0),
                  dict(case=1, draw={"CL_alpha": -0.2}, status="failed",
                       reason="lost", metrics={}, elapsed=2.0)])
        frame = st.to_dataframe()
    assert list(frame["case"]) == [0, 1]
    assert list(frame["status"]) == ["ok", "failed"]
    assert frame["draw.CL_alpha"].tolist() == [0.1, -0.2]
    assert frame["metrics.V_err_max_last"].iloc[0] == 0.5
    assert np.isnan(frame["metrics.V_err_max_last"].iloc[1])


def test_a_margins_table_and_a_comparison():
    L = ct.ss(ct.tf([4], [1, 2, 1]) * ct.tf([1], [0.1, 1]))
    rows = iictrl.margins_table({"u": iictrl.loop_margins(L)}, case=3)
    frame = rows.to_dataframe()
    assert frame.shape[0] == 1 and frame["case"].iloc[0] == 3
    assert frame["phase_margin"].iloc[0] == pytest.approx(
        rows[0]["phase_margin"])
    comparison = {"n": 2, "laws": {
        "ii-sigma": {"rms": {"p50": 0.1}, "status": "ok",
                     "time": np.arange(5.0)},
        "ii-pure": {"rms": {"p50": 0.3}, "status": "ok",
                    "time": np.arange(5.0)}}}
    frame = iictrl.to_dataframe(comparison)
    assert list(frame.index) == ["ii-sigma", "ii-pure"]
    assert frame.loc["ii-pure", "rms.p50"] == 0.3
    assert "time" not in frame.columns            # series stay out
    with pytest.raises(TypeError, match="to_dataframe takes"):
        iictrl.to_dataframe(3.0)


def test_without_pandas_the_error_names_the_extra(monkeypatch):
    real = builtins.__import__

    def no_pandas(name, *args, **kwargs):
        if name == "pandas":
            raise ImportError("No module named 'pandas'")
        return real(name, *args, **kwargs)
    monkeypatch.setattr(builtins, "__import__", no_pandas)
    with pytest.raises(ImportError, match=r"iictrl\[frames\]"):
        iictrl.to_dataframe([{"a": 1}])


def test_a_batch_gives_a_long_frame_and_a_mapping_of_arrays():
    """to_dataframe(BatchResult) was refused (issue 34)."""
    import iictrl
    from iictrl.studies.mds import mds_closed_loop
    loop = mds_closed_loop("sigma")
    T = np.linspace(0, 0.2, 21)
    res = iictrl.simulate_batch(loop, T, {"r": [[1.0] * 21, [2.0] * 21],
                                          "Delta": 0.0}, n=2)
    d = res.to_dict()
    assert set(d["outputs"]) == set(res.output_labels)
    i = res.output_labels.index("x1")
    assert np.array_equal(d["outputs"]["x1"], res.outputs[:, i])
    assert d["inputs"]["r"].shape == (2, 21)
    frame = iictrl.to_dataframe(res)
    assert list(frame.columns) == ["case", "status", "time", "kind",
                                   "signal", "value"]
    nx, ny, nu = loop.nstates, len(res.output_labels), loop.ninputs
    assert len(frame) == 2 * 21 * (nx + ny + nu)
    x1 = frame[(frame.case == 1) & (frame.kind == "output")
               & (frame.signal == "x1")]
    assert np.array_equal(x1["time"].to_numpy(), T)
    assert np.array_equal(x1["value"].to_numpy(),
                          d["outputs"]["x1"][1])
    r = frame[(frame.kind == "input") & (frame.signal == "r")
              & (frame.case == 1)]["value"]
    assert (r == 2.0).all()
