"""The tutorials in docs/ run as written (their python blocks, in order,
in one namespace) and show what they say."""

import pathlib
import re
import sys
import types

import numpy as np
import pytest

ROOT = pathlib.Path(__file__).parent.parent


def _blocks(name):
    text = (ROOT / "docs" / name).read_text()
    return re.findall(r"```python\n(.*?)```", text, re.S)


@pytest.mark.slow
def test_the_own_plant_tutorial_runs_on_every_backend(capsys, monkeypatch):
    """The blocks run as one script would: in a module the campaign's
    (forked) workers can import, so its functions pickle by name."""
    pytest.importorskip("numba")
    script = types.ModuleType("own_plant_tutorial")
    monkeypatch.setitem(sys.modules, script.__name__, script)
    ns = script.__dict__
    for block in _blocks("tutorial-own-plant.md"):
        exec(compile(block, "tutorial-own-plant.md", "exec"), ns)
    assert abs(ns["resp"].outputs["v"][-1] - 1.5) < 1e-2
    for other in ("same", "quick"):
        np.testing.assert_allclose(ns[other].outputs["v"],
                                   ns["resp"].outputs["v"], atol=1e-5)
    assert ns["batch"].status == ["ok"] * 4
    lin = ns["lin"]
    assert lin.A[0, 0] == pytest.approx(2 * -0.2 - 1.5 * np.sin(1.0) * 0.5,
                                        rel=1e-6)
    # the three-step arm: every campaign case ran and tracked, and the
    # margins at the plant input are finite with a stable closed loop
    out = ns["out"]
    assert out["status"] == {"ok": 16}
    # what the text says: σ-modification leaves a draw-dependent bias,
    # most (not all) cases end within 10 mrad, the worst within 20 mrad
    assert 0.6 <= out["tracking"]["q:x_d"]["share"] < 1.0
    assert out["percentiles"]["q_err_max_last"]["max"] < 0.02
    row = ns["table"][0]
    assert 0 < row["gain_margin_dB"] < np.inf
    assert 0 < row["phase_margin"] < 180 and row["closed_loop_stable"]
    # the fault: the plant sees 60 % of the motor's voltage from 3 s on,
    # and the adaptive loop still ends on the reference
    hurt = ns["hurt"]
    late = hurt.time >= 3.0
    np.testing.assert_array_equal(hurt.outputs["v_act_scaled"][late],
                                  hurt.outputs["v_act"][late] * 0.6)
    assert abs(hurt.outputs["q"][-1] - 0.8) < 0.02


def test_the_tutorial_uses_public_names_only():
    code = "\n".join(_blocks("tutorial-own-plant.md"))
    assert "iictrl._" not in code and "from iictrl._" not in code
    assert "fast_nlsys" in code and "regressor" in code


def test_the_concepts_page_runs_as_written(capsys):
    """docs/concepts.md: its blocks build the MDS loop from public names
    and the compiled path equals the loop's simulation."""
    ns = {}
    for block in _blocks("concepts.md"):
        exec(compile(block, "concepts.md", "exec"), ns)
    assert ns["loop"].input_labels == ["r", "Delta"]
    assert abs(ns["same"].outputs["x1"] - ns["resp"].outputs["x1"]).max() \
        < 1e-6
    assert "ctrl_xi_x1" in ns["ctrl"].state_labels or any(
        "xi" in s for s in ns["ctrl"].state_labels)


def test_every_public_name_has_an_api_page():
    """14 of the 53 names in iictrl.__all__ had no API page (issue 34):
    the reference lists exactly the public names."""
    import iictrl
    text = (ROOT / "docs" / "api.rst").read_text()
    listed = re.findall(r"^   ([A-Za-z_]\w*)\s*$", text, re.M)
    assert sorted(listed) == sorted(set(listed)), "listed twice"
    assert set(listed) == set(iictrl.__all__)


def test_the_link_inventories_name_what_the_installed_packages_have():
    """docs/_inventories/ stands in for the inventories intersphinx would
    download: each Python name in it exists in the installed package (a
    python-control upgrade that drops a name fails here, not as a dead
    link; docs/_inventories/build.py writes them again)."""
    import importlib.util
    import zlib

    inv = ROOT / "docs" / "_inventories"
    spec = importlib.util.spec_from_file_location("build", inv / "build.py")
    build = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(build)
    for name in ("control", "numpy", "scipy"):
        raw = (inv / f"{name}.inv").read_bytes()
        rows = zlib.decompress(raw.split(b"zlib.\n", 1)[1]).decode()
        names = [r.split()[0] for r in rows.splitlines()
                 if r.split()[1].startswith("py:")]
        assert names, name
        missing = [full for full in names if build.lookup(full) is None]
        assert not missing, f"not in the installed {name}: {missing}"
