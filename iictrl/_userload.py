"""A user's loop on the command line: loading its building function
(``--loop FILE.py:FUNCTION`` or ``--loop package.module:FUNCTION``) or
its design file (``--loop FILE.toml``), its held inputs (``--input``)
and operating point (``--at``).

Loading runs the user's code: the command line says so in its help, and
takes only a path the user names (no search of the working folder, no
file found by a pattern).
"""

import os

from ._usercode import checked_loop, load_function

__all__ = []


def _design_file(spec):
    return isinstance(spec, str) and spec.endswith(".toml") and \
        ":" not in os.path.basename(spec)


def build_loop(spec, option="--loop"):
    """The loop the function of `spec` returns (one of
    :func:`iictrl.closed_loop`, checked), or the loop of a design file
    ``FILE.toml`` (:class:`iictrl.design.Design`)."""
    if _design_file(spec):
        from .design import Design
        try:
            return Design.load(spec).loop()
        except (ValueError, TypeError, ImportError) as exc:
            raise ValueError(f"{option} {spec!r}: {exc}") from exc
    fun = load_function(spec, option)
    try:
        loop = fun()
    except Exception as exc:
        raise ValueError(f"{option} {spec!r} raised {type(exc).__name__}: "
                         f"{exc}") from exc
    return checked_loop(loop, f"{option} {spec!r}")


class UserLoop:
    """A picklable builder of a user's loop by its ``--loop`` spec: a
    worker process loads the file (or module) itself and calls the
    function (a file's path is made absolute where the spec is read)."""

    def __init__(self, spec, option="--loop"):
        if _design_file(spec):
            from .design import Design
            try:
                Design.load(spec)              # checked here, at once
            except (ValueError, TypeError, ImportError) as exc:
                raise ValueError(f"{option} {spec!r}: {exc}") from exc
            self.spec, self.option = os.path.abspath(spec), option
            return
        load_function(spec, option)            # checked here, at once
        where, name = spec.split(":")
        if where.endswith(".py") or os.sep in where:
            where = os.path.abspath(where)
        self.spec, self.option = f"{where}:{name}", option

    def __call__(self):
        return build_loop(self.spec, self.option)

    def __repr__(self):
        return f"UserLoop({self.spec!r})"


def parse_box(items, option="--box"):
    """``{'block.param': (lo, hi)}`` from ``BLOCK.PARAM=LO:HI`` strings
    (ValueError naming `option` and the item)."""
    import math
    box = {}
    for item in items or []:
        name, sep, rng = item.partition("=")
        lo, sep2, hi = rng.partition(":")
        if not sep or not sep2 or name.count(".") != 1 or \
                not all(name.split(".")):
            raise ValueError(f"{option} must be BLOCK.PARAM=LO:HI, got "
                             f"{item!r}")
        try:
            bounds = (float(lo), float(hi))
        except ValueError:
            raise ValueError(f"{option} {name}: LO and HI must be numbers, "
                             f"got {rng!r}") from None
        if not all(math.isfinite(b) for b in bounds) or \
                bounds[0] > bounds[1]:
            raise ValueError(f"{option} {name}: need finite LO <= HI, got "
                             f"{rng!r}")
        if name in box:
            raise ValueError(f"{option} {name} is given twice")
        box[name] = bounds
    return box


def held_inputs(loop, items):
    """The loop's inputs [their units] from `items` (``--input
    NAME=VALUE`` strings), the rest at their declared defaults."""
    import numpy as np
    given = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        if not sep or name not in loop.input_labels:
            raise ValueError(f"--input must be NAME=VALUE with NAME one of "
                             f"{loop.input_labels}, got {item!r}")
        try:
            given[name] = float(value)
        except ValueError:
            raise ValueError(f"--input {name}: not a number: "
                             f"{value!r}") from None
        if not np.isfinite(given[name]):
            raise ValueError(f"--input {name} must be finite, got {value}")
    defaults = loop.wiring.get("defaults") or {}
    missing = [n for n in loop.input_labels
               if n not in given and n not in defaults]
    if missing:
        raise ValueError(f"--input: give a value for {missing} (no "
                         f"declared default)")
    return np.array([given.get(n, defaults.get(n, 0.0))
                     for n in loop.input_labels], float)


def operating_point(loop, u_op, at):
    """``margins --loop --at``: states, inputs, max |dx/dt| and a
    description of the operating point (the equilibrium refined from the
    initial state, default, or the state of a run to a time [s])."""
    import numpy as np
    from .margins import refine_equilibrium, state_at
    from .wiring import initial_state
    x0 = initial_state(loop)
    at = "equilibrium" if at is None else at
    if at == "equilibrium":
        x_op, res = refine_equilibrium(loop, x0, u_op)
        return x_op, u_op, res, (f"equilibrium from the initial state (max "
                                 f"|dx/dt| {res:.2g})")
    if not isinstance(at, float):
        raise ValueError(f"--at for --loop must be a time [s] or "
                         f"equilibrium, got {at!r}")
    from .simulation import simulate
    T = np.linspace(0.0, at, max(2, int(round(at / 0.01)) + 1)) \
        if at > 0 else np.array([0.0, 1e-9])
    resp = simulate(loop, T, dict(zip(loop.input_labels, u_op)), x0)
    x_op, u_op = state_at(resp, at)
    res = float(np.max(np.abs(loop.dynamics(at, x_op, u_op))))
    return x_op, u_op, res, f"t = {at:g} s of a run from the initial state"
