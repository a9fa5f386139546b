"""The recorded straight-line code of a kernel (iictrl.backends.trace) is
the kernel: the same numbers, bit for bit, for every adaptive law."""

import re

import numpy as np
import pytest

from iictrl.backends import trace as tr
from iictrl.backstepping import find_law, ii_law, ii_work_rows
from iictrl.studies.laws import LAWS, mds_law_loop


def _law(name):
    loop = mds_law_loop(name)
    laws = [find_law(s) for s in loop.syslist]
    return next(law for law in laws if law is not None)


def _traced_law(law):
    """The law traced for its layout, as a Python function of the
    arrays (t, x, u, P, phi1, phi2, drift) -> (dx, y, nbad)."""
    lay, p = law.layout()
    nx, ny = len(law.states), len(law.outputs)
    n1 = sum(st.p1 for st in law.steps)
    n2 = sum(st.p2 for st in law.steps)
    ns = len(law.steps)
    tape = tr.Tape()

    def leaves(name, n):
        return tr.leaves(tape, [f"{name}[{i}]" for i in range(n)])
    _, (dx, y, nbad) = tr.trace(ii_law, (
        tape.leaf("t"), leaves("x", nx), leaves("u", len(law.inputs)),
        leaves("P", len(p)), np.asarray(lay), leaves("phi1", n1),
        leaves("phi2", n2), leaves("drift", ns), np.empty(0, object),
        np.full(nx, None, object), np.full(ny, None, object),
        np.full(ii_work_rows(np.asarray(lay)), None, object)), tape)
    outs = ([(f"dx[{i}]", v) for i, v in enumerate(dx)]
            + [(f"y[{i}]", v) for i, v in enumerate(y)])
    body = tr.render(tape, outs, "    ", (nbad,))
    text = ("def f(t, x, u, P, phi1, phi2, drift):\n"
            f"    dx = np.empty({nx})\n    y = np.empty({ny})\n"
            + "\n".join(body) + f"\n    return dx, y, {tr.source(nbad)}\n")
    ns_ = {"np": np}
    exec(compile(text, "<traced>", "exec"), ns_)     # noqa: S102 (own)
    return ns_["f"], text, (lay, p, n1, n2, ns)


@pytest.mark.parametrize("name", LAWS)
def test_the_traced_law_is_the_law_bit_for_bit(name):
    law = _law(name)
    f, text, (lay, p, n1, n2, ns) = _traced_law(law)
    # no layout integer is read at run time: the code has no loop, no
    # branch and no index into the layout
    assert not re.search(r"\b(for|if|while|lay)\b", text.split("\n", 3)[3])
    rng = np.random.default_rng(7)
    for trial in range(20):
        x = rng.normal(size=len(law.states))
        u = rng.normal(size=len(law.inputs))
        phi1, phi2 = rng.normal(size=n1), rng.normal(size=n2)
        drift = rng.normal(size=ns)
        if trial == 0:
            phi2[:] = 0.0            # ĝ = 0: the law's count of bad steps
        with np.errstate(all="ignore"):
            dx, y, nbad = f(0.0, x, u, p, phi1, phi2, drift)
            rdx, ry, rbad = ii_law(0.0, x, u, p, lay, phi1, phi2, drift,
                                   np.zeros(0))
        assert np.array_equal(dx, rdx, equal_nan=True)
        assert np.array_equal(y, ry, equal_nan=True)
        assert nbad == rbad
        assert trial or nbad > 0


def test_a_branch_on_a_parameter_is_not_traced():
    """A branch on a parameter read at run time (as modified_rate's dead
    zone once was, on e0 > 0): tracing says so."""
    def dead_zone(s, e0):
        return s * 2.0 if e0 > 0.0 else s
    tape = tr.Tape()
    with pytest.raises(tr.NotTraceable, match="branch"):
        tr.trace(dead_zone, (tape.leaf("x[0]"), tape.leaf("P[0]")), tape)


def _trace_one(fun, n=2):
    tape = tr.Tape()
    x = tr.leaves(tape, [f"x[{i}]" for i in range(n)])
    return tr.trace(fun, (x,), tape)


@pytest.mark.parametrize("body, why", [
    (lambda x: x[0] if x[1] > 0 else x[1], "branch"),
    (lambda x: x[int(x[0])], "index"),
    (lambda x: np.where(x[0] > 0, x[0], x[1]), "np.where"),
    (lambda x: float(x[0]) * 2.0, "run-time value"),
])
def test_what_depends_on_a_run_time_value_is_not_traceable(body, why):
    with pytest.raises(tr.NotTraceable, match=why):
        _trace_one(body)


def test_only_the_statements_an_output_needs_are_written():
    def fun(x):
        unused = np.sin(x[1]) * 3.0           # noqa: F841 (not written)
        return np.minimum(x[0] * 2.0, 1.0) + np.abs(x[0])
    tape, res = _trace_one(fun)
    lines = tr.render(tape, [("out", res)], "")
    text = "\n".join(lines)
    assert "sin" not in text and "x[1]" not in text
    assert lines[-1].startswith("out = ")
    for v in (-3.0, 0.2, np.nan):
        ns = {"np": np, "x": np.array([v, 1.0])}
        exec(text, ns)                       # noqa: S102 (own source)
        assert np.array_equal(ns["out"], fun(np.array([v, 1.0])),
                              equal_nan=True)


def test_an_operation_repeated_on_the_same_operands_is_recorded_once():
    """Two kernels traced on one tape (a block's output and update) and a
    kernel that repeats itself: each operation of the same operands is
    one statement, whose value both use (the same bits: it is pure)."""
    def output(x):
        return np.exp(-x[0] / 7.0) * x[1]

    def update(x):
        q = np.exp(-x[0] / 7.0)
        return q * np.sin(x[1]) + np.exp(-x[0] / 7.0) * np.sin(x[1])
    tape = tr.Tape()
    x = tr.leaves(tape, ["x[0]", "x[1]"])
    _, y = tr.trace(output, (x,), tape)
    _, d = tr.trace(update, (x,), tape)
    text = "\n".join(tr.render(tape, [("y", y), ("d", d)], ""))
    assert text.count("np.exp(") == 1 and text.count("np.sin(") == 1
    assert text.count("x[0]") == 1
    for v in ([0.3, -2.0], [np.inf, 1.0]):
        ns = {"np": np, "x": np.array(v)}
        exec(text, ns)                       # noqa: S102 (own source)
        assert ns["y"] == output(np.array(v))
        assert np.array_equal(ns["d"], update(np.array(v)), equal_nan=True)
    # a different operand, or another operation, is a new statement
    _, e = tr.trace(lambda x: np.exp(-x[1] / 7.0) + np.cos(x[1]), (x,), tape)
    text = "\n".join(tr.render(tape, [("e", e)], ""))
    assert text.count("np.exp(") == 1 and "np.cos(" in text and \
        "x[1]" in text


def test_concrete_values_are_computed_at_tracing_and_written_exactly():
    def fun(x):
        return x[0] * (0.1 + 0.2) + np.inf * 0.0 + x[1] ** 2
    tape, res = _trace_one(fun)
    text = "\n".join(tr.render(tape, [("out", res)], ""))
    assert repr(0.1 + 0.2) in text and "np.nan" in text
    ns = {"np": np, "x": np.array([0.7, -3.0])}
    exec(text, ns)                           # noqa: S102 (own source)
    with np.errstate(invalid="ignore"):
        assert np.array_equal(ns["out"], fun(np.array([0.7, -3.0])),
                              equal_nan=True)


@pytest.mark.parametrize("body", [
    lambda x: x @ x,
    lambda x: np.dot(x, x),
    lambda x: np.sum(x),
    lambda x: x.sum(),
])
def test_products_and_reductions_over_arrays_are_not_traced(body):
    """numba computes them in an order of its own (BLAS for a product):
    such a kernel is compiled as written, not recorded."""
    with pytest.raises(tr.NotTraceable, match="reduction"):
        _trace_one(body, n=3)


def test_the_lockstep_guard_clears_exactly_the_columns_not_finite():
    pytest.importorskip("numba")
    from iictrl.backends.kernels import finite_columns
    a = np.ones((5, 7))
    a[0, 1] = np.nan
    a[4, 2] = np.inf
    a[2, 3] = -np.inf
    a[1, 4] = 1.7e308           # finite, near the largest double
    a[:, 5] = -0.0
    a[3, 6] = -1.7e308
    ok = np.ones(7, np.int64)
    ok[0] = 0                   # a cleared case stays cleared
    finite_columns(a, ok)
    assert ok.tolist() == [0, 0, 0, 0, 1, 1, 1]
