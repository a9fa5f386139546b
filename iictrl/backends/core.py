"""The compiled interconnection: wiring resolved once, blocks called directly.

:class:`CompiledSystem` is what :func:`iictrl.backends.compiled.compile_system`
returns (see :mod:`iictrl.backends.compiled` for the paths it serves). It lives
here, apart from the front door, so that the numba backend
(:mod:`iictrl.backends.fused`, whose
:class:`~iictrl.backends.fused.FusedSystem` extends it) and
:mod:`iictrl.backends.compiled` (which dispatches to that backend) import it
without importing each other.
"""


import numpy as np
import control as ct

from .ordered import _Mat, check_params, order_system
from ..errors import IictrlError

__all__ = ["CompiledSystem"]

#: Errors that stop one case of a batch (the others go on): iictrl's
#: guards and floating-point traps. Anything else is a bug and propagates.
_CASE_ERRORS = (IictrlError, FloatingPointError, ZeroDivisionError,
                OverflowError)


class CompiledSystem:
    """An interconnected system with its wiring resolved (see module doc).

    Made by :func:`compile_system`. It has the signal names, sizes and
    ``name`` of the system it was compiled from, and the methods
    :meth:`dynamics` and :meth:`output` for a single case (1-D state) or a
    batch (state of shape (nstates, N)). ``iictrl.simulate`` accepts it in
    place of the system (the fast single-run path); :func:`simulate_batch`
    runs batches.

    Attributes
    ----------
    system : InterconnectedSystem
        The source system.
    batch_blocks, safe_blocks : list of str
        Blocks evaluated for all cases at once, and case by case.
    """

    def __init__(self, sys):
        if not isinstance(sys, ct.InterconnectedSystem) or isinstance(
                sys, ct.StateSpace):
            raise TypeError(f"sys must be a nonlinear InterconnectedSystem "
                            f"(e.g. from iictrl.closed_loop), got "
                            f"{type(sys).__name__}")
        ordered = order_system(sys)
        self.system = sys
        self.name = sys.name
        self.nstates, self.ninputs = sys.nstates, sys.ninputs
        self.noutputs = sys.noutputs
        self.state_labels = list(sys.state_labels)
        self.input_labels = list(sys.input_labels)
        self.output_labels = list(sys.output_labels)
        self._walk = walk = ordered.walk
        nout = walk.nout
        self._nout, self._nz = nout, walk.nz
        self.blocks = walk.blocks
        self.batch_blocks = [b.name for b in self.blocks if b.batch]
        self.safe_blocks = [b.name for b in self.blocks if not b.batch]
        # system outputs from [block outputs; block inputs]
        omap = np.asarray(ordered.output_map)
        self._omap = omap
        # outputs that each select one signal (the usual case): a gather
        nz = np.count_nonzero(omap, axis=1)
        cols = np.argmax(omap != 0, axis=1)
        self._ogather = cols if np.all(nz == 1) and np.all(
            omap[np.arange(len(cols)), cols] == 1.0) else None
        self._omat = _Mat(omap)
        self._state_owner = []
        for b in self.blocks:
            self._state_owner += [(b.name, s) for s in b.sys.state_labels]
        self.set_params(None)

    # -- parameters ---------------------------------------------------------
    def set_params(self, params=None):
        """Per-block parameter overrides ``{block name: {name: value}}``.

        In a batch, a value may be an array over the cases (shape (N,))
        for blocks that declare batch support; e.g. the AHV plant's
        ``{'ahv': {'ahv': AHVParameters.with_uncertainty_batch(draws)}}``.
        """
        self._params = check_params(
            [b.sys for b in self.blocks if b.kind == "nl"],
            dict(params or {}), per_block=True)

    def _update_params(self, params=None):
        # what iictrl.simulate calls (python-control's name): system-level
        # parameters go to every block, as in python-control; None keeps
        # what set_params set
        if params:
            blocks = [b.sys for b in self.blocks if b.kind == "nl"]
            check_params(blocks, params)
            self.set_params({b.name: {k: v for k, v in params.items()
                                      if k in (b.params or {})}
                             for b in blocks})

    # -- evaluation: the Walk of the ordered system, with this system's
    # parameters, for one case (1-D arrays) or a batch (a trailing case
    # axis); a batch sums in a fixed order, so a case gives the same bits
    # in a batch of any size (one case alone: to rounding, A @ x)
    def _signals(self, t, x, u):
        return self._walk.signals(t, x, u, self._params)

    # these are the names iictrl.simulate (and python-control) use
    def _rhs(self, t, x, u):
        return self._walk.derivative(t, x, self._signals(t, x, u),
                                     self._params)

    def _out(self, t, x, u):
        Z = self._signals(t, x, u)
        full = np.concatenate([Z[:self._nout], self._walk.block_inputs(Z)])
        if self._ogather is not None:
            return full[self._ogather]
        return self._omat(full)

    def dynamics(self, t, x, u):
        """dx/dt; `x` (nstates,) and `u` (ninputs,), or a batch with a
        trailing case axis."""
        x, u = np.asarray(x, float), np.asarray(u, float)
        return self._rhs(t, x, u.reshape(-1) if x.ndim == 1 else u)

    def output(self, t, x, u):
        """System outputs (same shapes as :meth:`dynamics`)."""
        x, u = np.asarray(x, float), np.asarray(u, float)
        return self._out(t, x, u.reshape(-1) if x.ndim == 1 else u)

    def signal_owner(self, state_index):
        """``(block, state)`` names of a state index."""
        return self._state_owner[state_index]


def _slice_param(value, idx, n):
    """The cases `idx` of a parameter that may hold per-case arrays: an
    (N, ...) array, or an object with a ``take_cases(idx)`` method."""
    if isinstance(value, np.ndarray) and value.ndim >= 1 and \
            value.shape[0] == n:
        return value[idx]
    take = getattr(value, "take_cases", None)
    if callable(take):           # e.g. a batched AHVParameters
        return take(idx)
    return value
