"""Pickling of python-control's `StateSpace` (internal).

python-control 0.10 gives every `StateSpace` two lambdas made in its
``__init__`` (its update and output functions, as a `NonlinearIOSystem`),
so a `StateSpace` block, and any loop holding one, cannot be pickled:
``Can't pickle local object 'StateSpace.__init__.<locals>.<lambda>'``.
iictrl registers, with :mod:`copyreg`, a reduction of exactly that class
to its matrices, time base, signal names, name and parameters; loading
builds the same system with `control.ss` (the lambdas are made anew).
Nothing else about the class changes, and a pickle python-control could
already make is not affected (subclasses keep their own pickling).
"""

import copyreg

import control as ct

__all__ = []


def _rebuild_statespace(A, B, C, D, dt, name, inputs, outputs, states,
                        params):
    sys = ct.ss(A, B, C, D, dt, name=name, inputs=inputs, outputs=outputs,
                states=states)
    sys.params = params
    return sys


def _reduce_statespace(sys):
    return _rebuild_statespace, (
        sys.A, sys.B, sys.C, sys.D, sys.dt, sys.name,
        list(sys.input_labels), list(sys.output_labels),
        list(sys.state_labels), dict(getattr(sys, "params", {}) or {}))


def install():
    """Register the reduction (idempotent)."""
    copyreg.pickle(ct.StateSpace, _reduce_statespace)
