"""Ahead-of-time compiled single runs (iictrl.backends.aot).

The extension module is built from the same generated source and the same
integrator as the just-in-time path, so its runs must be those runs bit
for bit; a later process must import it from the cache without compiling,
and must not import a file that others could have written.
"""

import os
import stat
import subprocess
import sys
import textwrap

import numpy as np
import pytest

pytest.importorskip("numba")

import iictrl                                               # noqa: E402
from iictrl.backends.compiled import compile_system          # noqa: E402
from iictrl.studies.mds import mds_closed_loop               # noqa: E402


def test_ahead_of_time_needs_the_numba_backend():
    sys_ = mds_closed_loop("sigma")
    with pytest.raises(ValueError, match="ahead_of_time=True needs "
                       "backend='numba', got backend='numpy'"):
        compile_system(sys_, ahead_of_time=True)
    with pytest.raises(ValueError, match="ahead_of_time must be True or "
                       "False, got 'yes'"):
        compile_system(sys_, backend="numba", ahead_of_time="yes")


# a later process: the module must come from the cache (building it
# raises); prints the final state of the run
_LATER = textwrap.dedent("""
    import numpy as np, iictrl
    import iictrl.backends.aot as aot
    def refuse(*args):
        raise SystemExit("built again")
    aot.build = refuse
    from iictrl.backends.compiled import compile_system
    from iictrl.studies.mds import mds_closed_loop
    fast = compile_system(mds_closed_loop("sigma"), backend="numba",
                          ahead_of_time=True)
    T = np.linspace(0, 8, 161)
    r = iictrl.simulate(fast, T, {"r": np.where(T < 1, 0.0, 1.0)})
    print(repr(r.states[:, -1].tolist()))
""")


def _later(env):
    return subprocess.run([sys.executable, "-c", _LATER], env=env,
                          capture_output=True, text=True)


@pytest.mark.slow
def test_ahead_of_time_runs_are_the_just_in_time_runs(tmp_path,
                                                      monkeypatch):
    """Fig. 2 loop: the same states and outputs bit for bit (both holds),
    the same derivatives, the same named guard error; the module is kept
    private in the cache and imported, not built, by a later process,
    unless it has become writable by others."""
    monkeypatch.setenv("IICTRL_CACHE_DIR", str(tmp_path))
    loop = mds_closed_loop("sigma")
    fast = compile_system(loop, backend="numba", ahead_of_time=True)
    jit = compile_system(loop, backend="numba")
    assert fast._aot is not None and jit._aot is None
    T = np.linspace(0, 8, 161)
    U = {"r": np.where(T < 1, 0.0, 1.0)}
    runs = {}
    for hold in ("linear", "zoh"):
        a = runs[hold] = iictrl.simulate(fast, T, U, hold=hold)
        b = iictrl.simulate(jit, T, U, hold=hold)
        assert np.array_equal(a.states, b.states), hold
        assert np.array_equal(a.outputs, b.outputs), hold
    rng = np.random.default_rng(7)
    x0 = iictrl.initial_state(loop)
    for _ in range(5):
        x = x0 + rng.standard_normal(x0.size)
        u = rng.standard_normal(loop.ninputs)
        assert np.array_equal(fast.dynamics(0.3, x, u),
                              jit.dynamics(0.3, x, u))
        assert np.array_equal(fast.output(0.3, x, u), jit.output(0.3, x, u))
    # the guard: θ̂(1/m) = 0 makes ĝ vanish at t = 0, named as on numpy
    x0[loop.state_labels.index("ctrl_thetahat_inv_m")] = 0.0
    with pytest.raises(iictrl.VanishingEffectivenessError) as err:
        iictrl.simulate(fast, T[:21], {"r": 1.0}, x0)
    assert (err.value.block, err.value.signal, err.value.t) == (
        "ctrl", "ghat_x2", 0.0)
    # kept private in the cache folder
    built = [p for p in os.listdir(tmp_path) if p.startswith("iictrl_aot_")]
    assert len(built) == 1, built
    path = tmp_path / built[0]
    assert os.stat(path).st_mode & 0o077 == 0
    # a later process imports it (the run's last state, to the bit)
    env = dict(os.environ, IICTRL_CACHE_DIR=str(tmp_path))
    out = _later(env)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == repr(runs["linear"].states[:, -1].tolist())
    # writable by the group: not imported, so built again
    os.chmod(path, stat.S_IMODE(os.stat(path).st_mode) | stat.S_IWGRP)
    out = _later(env)
    assert out.returncode != 0 and "built again" in out.stderr
