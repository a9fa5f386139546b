"""Designs that can be saved and shipped (issue 34, item 4): every block
kind iictrl builds, users' `fast_nlsys` and `regressor` blocks and whole
loops pickle, and the loaded object computes the same numbers, bit for
bit.

Before: ``Can't pickle <class 'iictrl.fastsys.params'>`` (a fast_nlsys
block), ``Can't pickle local object 'StateSpace.__init__.<locals>.
<lambda>'`` (python-control's StateSpace, so every loop holding a
prefilter or an actuator), and the closures of python-control's
InterconnectedSystem.
"""

import pickle

import numpy as np
import pytest

import iictrl
from iictrl.studies.mds import mds_closed_loop

from test_fastsys import _loop as user_loop          # a plant of the tests'
from test_generic_chain import _chain_loop


def _same_numbers(a, b, rng, points=5):
    """dynamics and output of `a` and `b` agree bit for bit at random
    points."""
    for _ in range(points):
        x = rng.normal(size=a.nstates)
        u = rng.normal(size=a.ninputs)
        if a.nstates:
            assert np.array_equal(a.dynamics(0.3, x, u),
                                  b.dynamics(0.3, x, u))
        assert np.array_equal(a.output(0.3, x, u), b.output(0.3, x, u))


def _blocks():
    from iictrl.plants.ahv import ahv_actuators, ahv_flexible, ahv_rigid
    return {
        "fast_nlsys (user)": lambda: iictrl.fast_nlsys(
            _module_level_update, None, states=1, inputs=1, outputs=1,
            name="lag", params={"a": 2.0}),
        "mds_plant": iictrl.mds_plant,
        "command_filter": lambda: iictrl.command_filter(
            "u_cd", 40, 1, -3, 3, 30),
        "reference_prefilter (StateSpace)": lambda:
            iictrl.reference_prefilter(2.0),
        "ii_controller (MDS)": lambda: iictrl.ii_controller(
            iictrl.mds_strict_feedback_model(),
            [iictrl.StepGains(k=10),
             iictrl.StepGains(k=5, r=[0.1, 0.1, 0.1, 0.01],
                              sigma=[2, 2, 2, 0.1],
                              theta_hat0=[1, 1, 1, 2])]),
        "ii_controller (user regressors)": lambda: [
            s for s in user_loop().syslist if s.name == "ctrl"][0],
        "ahv_rigid": ahv_rigid,
        "ahv_flexible": ahv_flexible,
        "ahv_actuators": ahv_actuators,
    }


def _module_level_update(t, x, u, p):
    return -p.a * x + u


@pytest.mark.parametrize("kind", list(_blocks()))
def test_every_block_kind_round_trips_bit_equal(kind, rng):
    blk = _blocks()[kind]()
    got = pickle.loads(pickle.dumps(blk))
    assert type(got) is type(blk)
    assert (got.name, got.input_labels, got.output_labels,
            got.state_labels) == (blk.name, blk.input_labels,
                                  blk.output_labels, blk.state_labels)
    _same_numbers(blk, got, rng)


@pytest.mark.parametrize("build", ["mds", "user", "chain", "ahv"])
def test_loops_round_trip_and_simulate_bit_equal(build):
    if build == "mds":
        loop, U = mds_closed_loop("sigma"), {"r": 1.0, "Delta": 0.0}
    elif build == "user":
        loop, U = user_loop(), {"r": 1.0}
    elif build == "chain":
        loop, U = _chain_loop()[0], {"r": 1.0}
    else:
        from iictrl.studies.laws import ahv_law_loop
        from iictrl.studies.ahv import AHVSettings, ahv_initial_state
        loop = ahv_law_loop("ii-sigma", AHVSettings())
        U = {"V_r": 7846.4 + 100.0, "h_r": 85000.0 + 1000.0}
    got = pickle.loads(pickle.dumps(loop))
    assert type(got) is type(loop)
    assert got.wiring == loop.wiring
    x0 = (ahv_initial_state(loop, AHVSettings())[0] if build == "ahv"
          else iictrl.initial_state(loop))
    T = np.linspace(0, 0.5, 51)
    a = iictrl.simulate(loop, T, U, x0)
    b = iictrl.simulate(got, T, U, x0)
    assert np.array_equal(a.states, b.states)
    assert np.array_equal(a.outputs, b.outputs)


def test_a_loaded_loop_compiles_to_the_same_numbers(rng):
    pytest.importorskip("numba")
    loop = user_loop()
    got = pickle.loads(pickle.dumps(loop))
    a = iictrl.compile_system(loop, backend="numba")
    b = iictrl.compile_system(got, backend="numba")
    assert a.source_path == b.source_path           # the same structure
    for _ in range(5):
        x = rng.normal(size=a.nstates)
        u = rng.normal(size=a.ninputs)
        assert np.array_equal(a.dynamics(0.0, x, u), b.dynamics(0.0, x, u))


def test_a_statespace_of_python_control_pickles_with_its_names():
    import control as ct
    sys = ct.ss([[-1.0]], [[2.0]], [[1.0]], [[0.0]], name="g",
                inputs=["v"], outputs=["y"], states=["s"])
    got = pickle.loads(pickle.dumps(sys))
    assert type(got) is ct.StateSpace and got.name == "g"
    assert (got.input_labels, got.output_labels, got.state_labels) == (
        ["v"], ["y"], ["s"])
    assert np.array_equal(got.A, sys.A) and np.array_equal(got.B, sys.B)
