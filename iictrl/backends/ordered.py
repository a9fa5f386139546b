"""One-pass, dependency-ordered evaluation of an interconnected system.

python-control 0.10 resolves the signals of an `InterconnectedSystem` by a
fixed-point iteration: every block's output function is first called with
the internal signals set to zero, then again until nothing changes. A block
with direct feedthrough (the I&I controller divides by ĝ, the AHV
regressors by V) is thereby evaluated at meaningless inputs, which can
raise spurious errors, and every block is evaluated several times per
right-hand-side call.

:class:`OrderedInterconnectedSystem` replaces that iteration: blocks
without direct feedthrough are evaluated first, then the feedthrough blocks
in topological order of their connections, each exactly once. A block
declares that it has no feedthrough with :func:`set_feedthrough`; a
`StateSpace` block has none when D = 0; any other block is assumed to have
one. A cycle of feedthrough blocks is an algebraic loop and raises
ValueError when the system is built.
"""

from dataclasses import dataclass
from typing import Optional

import numpy as np
import control as ct

__all__ = ["set_feedthrough", "has_feedthrough", "set_batch", "batch_functions",
           "set_kernel", "block_kernel", "BlockKernel", "RegressorKernel",
           "regressor_kernel", "set_param_check", "check_params",
           "OrderedInterconnectedSystem", "order_system"]

_ATTR = "_iictrl_feedthrough"
_BATCH = "_iictrl_batch"
_KERNEL = "_iictrl_kernel"
_PCHECK = "_iictrl_param_check"


@dataclass(frozen=True)
class BlockKernel:
    """Numba kernels of one block, for ``compile_system(sys,
    backend='numba')`` (:mod:`iictrl.backends.fused`).

    Parameters
    ----------
    update, output : callable or None
        Kernels ``f(t, x, u, p)`` returning dx [unit/s of each state] and
        y: numba-jitted functions (a plain function is jitted when the
        system is fused); None for a block without states, or (output)
        with outputs equal to its states. A ``'module:function'`` string
        is still accepted, with a DeprecationWarning.
    params : array_like
        The float values the kernels read, packed in the order the
        kernels document (or of `fields`).
    fields : tuple of (str, tuple), optional
        Names and shapes of the parameters: the kernels then receive `p`
        as a namedtuple of these fields (scalars for shape ``()``),
        built from `params` in order, instead of the float vector.
    """

    update: Optional[object]
    output: Optional[object]
    params: object = ()
    fields: Optional[tuple] = None


@dataclass(frozen=True)
class RegressorKernel:
    """Numba kernel of a regressor or drift of a
    :class:`~iictrl.backstepping.StrictFeedbackStep`.

    Parameters
    ----------
    function : callable
        A numba-jitted ``f(s, p)`` (a plain function is jitted when the
        system is fused) returning the regressor (1-D array, same entries
        as the Python callable) or the drift (float). A
        ``'module:function'`` string is still accepted, with a
        DeprecationWarning.
    signals : tuple of str
        Names of the measured signals `s` holds, in order.
    params : array_like
        Constants `p` [units as the kernel documents].
    fields : tuple of (str, tuple), optional
        As for :class:`BlockKernel`: `p` as a namedtuple.
    """

    function: object
    signals: tuple
    params: object = ()
    fields: Optional[tuple] = None


def set_kernel(sys, factory):
    """Declare the numba kernels of a block (:mod:`iictrl.backends.fused`).

    Parameters
    ----------
    sys : NonlinearIOSystem
    factory : callable
        ``factory(params) -> BlockKernel``, called with the block's
        parameter dict in effect for a run (so per-run overrides, e.g. a
        ΔC draw of the AHV, reach the kernel); it may return None when the
        block has no kernel in that configuration (e.g. a scheduled fault).

    Returns
    -------
    sys
    """
    if not callable(factory):
        raise TypeError(f"factory must be callable, got {factory!r}")
    setattr(sys, _KERNEL, factory)
    return sys


def block_kernel(sys):
    """The kernel factory of a block (see :func:`set_kernel`), or None."""
    return getattr(sys, _KERNEL, None)


def regressor_kernel(fun):
    """The :class:`RegressorKernel` of a regressor or drift callable, or
    None.

    A function declares it with an attribute ``_iictrl_kernel`` (a
    callable returning the RegressorKernel); a bound method, through a
    method ``_iictrl_kernel(name)`` of its object, given the method's
    name.
    """
    decl = getattr(fun, _KERNEL, None)
    if decl is not None:
        return decl()
    owner = getattr(fun, "__self__", None)
    decl = getattr(owner, _KERNEL, None)
    if decl is not None:
        return decl(fun.__name__)
    return None


def set_param_check(sys, check):
    """Declare the physical checks of a block's parameters.

    Parameters
    ----------
    sys : NonlinearIOSystem
    check : callable
        ``check(params)`` with the block's parameter dict in effect for a
        run (its own `params` merged with the overrides); raises
        ValueError or TypeError naming the parameter and its allowed
        range. Values may be arrays over the cases of a batch.

    Returns
    -------
    sys
    """
    if not callable(check):
        raise TypeError(f"check must be callable, got {check!r}")
    setattr(sys, _PCHECK, check)
    return sys


def check_params(blocks, params, where="params", per_block=False):
    """Check run-time parameter overrides against the blocks' parameters.

    Parameters
    ----------
    blocks : sequence of InputOutputSystem
    params : dict or None
        Flat ``{name: value}`` (python-control's system-level form: each
        value goes to every block that has the parameter) or, with
        `per_block`, ``{block name: {name: value}}``.
    where : str
        Name of the argument, for the messages.

    Returns
    -------
    dict
        ``{block name: parameters in effect}``: each block's own `params`
        with the overrides that apply to it.

    Raises
    ------
    TypeError
        `params` is not a dict.
    ValueError
        A name no block has (the message lists the valid ones), or a value
        a block's check (:func:`set_param_check`) refuses.
    """
    params = {} if params is None else params
    if not isinstance(params, dict):
        raise TypeError(f"{where} must be a dict, got "
                        f"{type(params).__name__}")
    owned = {b.name: dict(getattr(b, "params", {}) or {}) for b in blocks}
    if per_block:
        unknown = sorted(set(params) - set(owned))
        if unknown:
            raise ValueError(f"{where}: unknown block(s) {unknown}; blocks "
                             f"are {sorted(owned)}")
        for name, over in params.items():
            if not isinstance(over, dict):
                raise TypeError(f"{where}[{name!r}] must be a dict of "
                                f"parameters, got {type(over).__name__}")
            bad = sorted(set(over) - set(owned[name]))
            if bad:
                raise ValueError(f"{where}[{name!r}]: unknown parameter(s) "
                                 f"{bad}; block '{name}' has "
                                 f"{sorted(owned[name])}")
        merged = {n: {**owned[n], **params.get(n, {})} for n in owned}
    else:
        valid = sorted({k for own in owned.values() for k in own})
        bad = sorted(set(params) - set(valid), key=str)
        if bad:
            raise ValueError(f"{where}: unknown parameter(s) {bad}; the "
                             f"parameters of this system are {valid}")
        merged = {n: {**own, **{k: params[k] for k in own if k in params}}
                  for n, own in owned.items()}
    for b in blocks:
        check = getattr(b, _PCHECK, None)
        if check is None:
            continue
        try:
            check(merged[b.name])
        except (TypeError, ValueError) as exc:
            raise type(exc)(f"{where} of block '{b.name}': {exc}") from None
    return merged


def set_feedthrough(sys, feedthrough):
    """Declare whether the outputs of `sys` depend directly on its inputs."""
    setattr(sys, _ATTR, bool(feedthrough))
    return sys


def has_feedthrough(sys):
    """True unless `sys` is known to have outputs independent of inputs."""
    flag = getattr(sys, _ATTR, None)
    if flag is not None:
        return flag
    if isinstance(sys, ct.StateSpace):
        return bool(np.any(sys.D))
    return True


def set_batch(sys, functions=True):
    """Declare that a block can be evaluated for a batch of cases at once.

    The compiled simulation path (:mod:`iictrl.backends.compiled`) then calls the
    block once per right-hand side for all N cases, with states of shape
    (nstates, N) and inputs of shape (ninputs, N), and expects (nstates, N)
    and (noutputs, N) back; parameter values may be arrays of shape (N,)
    (one value per case). Blocks without the declaration are evaluated
    case by case (the safe path).

    Parameters
    ----------
    sys : NonlinearIOSystem
    functions : True or (update, output)
        True: the block's own ``updfcn``/``outfcn`` broadcast over a
        trailing batch axis. A pair: batch versions with the signature
        ``(t, X, U, params)`` (either may be None for a block without
        states or with outputs equal to its states).

    Returns
    -------
    sys
    """
    if functions is not True:
        upd, out = functions
        functions = (upd, out)
    setattr(sys, _BATCH, functions)
    return sys


def batch_functions(sys):
    """The batch (update, output) pair of a block, or None (see
    :func:`set_batch`)."""
    flag = getattr(sys, _BATCH, None)
    if flag is None:
        return None
    if flag is True:
        return (getattr(sys, "updfcn", None), getattr(sys, "outfcn", None))
    return flag


class OrderedInterconnectedSystem(ct.InterconnectedSystem):
    """InterconnectedSystem evaluated block by block in dependency order.

    Created by :func:`order_system` (and so by
    :func:`~iictrl.wiring.closed_loop`); it behaves like its parent class
    everywhere else.
    """

    def _plan(self):
        plan = getattr(self, "_iictrl_plan", None)
        if plan is not None:
            return plan
        nsys = len(self.syslist)
        in_sl = [slice(o, o + s.ninputs)
                 for o, s in zip(self.input_offset, self.syslist)]
        out_sl = [slice(o, o + s.noutputs)
                  for o, s in zip(self.output_offset, self.syslist)]
        st_sl = [slice(o, o + s.nstates)
                 for o, s in zip(self.state_offset, self.syslist)]
        feed = [has_feedthrough(s) for s in self.syslist]
        owner = np.empty(sum(s.noutputs for s in self.syslist), dtype=int)
        for j, sl in enumerate(out_sl):
            owner[sl] = j
        deps = []
        for j in range(nsys):
            cols = np.flatnonzero(np.any(self.connect_map[in_sl[j]], axis=0))
            deps.append({int(owner[c]) for c in cols})
        order = [j for j in range(nsys) if not feed[j]]
        done = set(order)
        pending = [j for j in range(nsys) if feed[j]]
        while pending:
            ready = [j for j in pending
                     if all(d in done or not feed[d] for d in deps[j] - {j})
                     and (j not in deps[j])]
            if not ready:
                names = [self.syslist[j].name for j in pending]
                raise ValueError(f"algebraic loop among blocks with direct "
                                 f"feedthrough: {names}")
            for j in ready:
                order.append(j)
                done.add(j)
                pending.remove(j)
        plan = [(self.syslist[j], in_sl[j], out_sl[j], st_sl[j],
                 self.connect_map[in_sl[j]], self.input_map[in_sl[j]])
                for j in order]
        self._iictrl_plan = plan
        return plan

    def _compute_static_io(self, t, x, u):
        ninputs, noutputs = self.connect_map.shape
        ylist = np.zeros(noutputs + ninputs)
        y = ylist[:noutputs]
        for sys, isl, osl, ssl, cmap, imap in self._plan():
            y[osl] = np.reshape(
                sys._out(t, x[ssl], cmap @ y + imap @ u), -1)
        # inputs of blocks evaluated early (no feedthrough) were not final
        # when they were evaluated; their dynamics need the final values
        ulist = self.connect_map @ y + self.input_map @ u
        ylist[noutputs:] = ulist
        return ulist, ylist


def order_system(sys):
    """Turn an InterconnectedSystem into an :class:`OrderedInterconnectedSystem`.

    The object is converted in place (its class changes; no data is
    copied) and returned (a linear interconnection, a `LinearICSystem`, is
    returned unchanged); the evaluation plan is checked at once, so an
    algebraic loop raises ValueError here.
    """
    if not isinstance(sys, ct.InterconnectedSystem):
        raise TypeError(f"sys must be an InterconnectedSystem, got "
                        f"{type(sys).__name__}")
    if isinstance(sys, ct.StateSpace):
        # all blocks linear: python-control already holds the exact
        # (A, B, C, D) of the interconnection; nothing to reorder
        return sys
    sys.__class__ = OrderedInterconnectedSystem
    sys._iictrl_plan = None
    sys._plan()
    return sys
