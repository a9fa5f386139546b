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
in topological order of their connections, each exactly once. A
:class:`Block` declares whether it has feedthrough; a `StateSpace` block
has none when D = 0; any other block is assumed to have one. A cycle of
feedthrough blocks is an algebraic loop and raises ValueError when the
system is built.

What iictrl's backends need to know about a block beyond python-control's
fields (feedthrough, batch evaluation, numba kernel, parameter checks) are
attributes of :class:`Block`, a `NonlinearIOSystem` subclass, which every
iictrl block is. The setters :func:`set_feedthrough`, :func:`set_batch`,
:func:`set_kernel` and :func:`set_param_check` set them on a Block; on a
plain python-control block they still work, for this release, by storing
the declaration on the object, with a DeprecationWarning.
"""

from __future__ import annotations

import warnings

from dataclasses import dataclass
from typing import Optional

import numpy as np
import control as ct

__all__ = ["Block", "set_feedthrough", "has_feedthrough", "set_batch",
           "batch_functions",
           "set_kernel", "block_kernel", "BlockKernel", "RegressorKernel",
           "regressor_kernel", "set_param_check", "check_params",
           "OrderedInterconnectedSystem", "order_system", "Walk"]

# declarations on plain python-control blocks (deprecated) and the
# kernel declaration of regressor callables
_ATTR = "_iictrl_feedthrough"
_BATCH = "_iictrl_batch"
_KERNEL = "_iictrl_kernel"
_PCHECK = "_iictrl_param_check"


class Block(ct.NonlinearIOSystem):
    """A python-control `NonlinearIOSystem` with the declarations iictrl's
    backends read.

    Parameters
    ----------
    updfcn, outfcn : callable or None
        As for `control.NonlinearIOSystem`, ``f(t, x, u, params)``.
    feedthrough : bool, optional
        Whether the outputs depend directly on the inputs (default True;
        a block without feedthrough closes a loop without an algebraic
        loop and is evaluated first).
    batch : None, True or (update, output), optional
        Batch evaluation (see :func:`set_batch`): None, case by case;
        True, `updfcn`/`outfcn` themselves accept a trailing case axis; a
        pair, batch versions ``(t, X, U, params)``.
    kernel : callable, optional
        ``kernel(params) -> BlockKernel or None``, for the numba backend
        (see :func:`set_kernel`).
    param_check : callable, optional
        ``param_check(params)``, raising ValueError/TypeError for values a
        run must not use (see :func:`set_param_check`).
    **kwargs
        `inputs`, `outputs`, `states`, `params`, `name`, `dt`, as for
        `control.NonlinearIOSystem`.

    Attributes
    ----------
    feedthrough, batch, kernel, param_check
        The declarations (python-control's ``copy`` keeps them).
    """

    def __init__(self, updfcn, outfcn=None, *, feedthrough=True, batch=None,
                 kernel=None, param_check=None, **kwargs):
        super().__init__(updfcn, outfcn, **kwargs)
        # python-control fills a missing update (no states) or output (no
        # outputs) with a lambda of its __init__, which cannot be pickled:
        # the same function, at module level
        if updfcn is None and self.nstates == 0:
            self.updfcn = _nothing
        if outfcn is None and self.noutputs == 0:
            self.outfcn = _nothing
        self.feedthrough = bool(feedthrough)
        self.batch = _batch_value(batch)
        self.kernel = _callable(kernel, "kernel")
        self.param_check = _callable(param_check, "param_check")


def _nothing(t, x, u, params):
    """No values (the update of a block without states, the output of one
    without outputs), as python-control's own default."""
    return np.zeros(0)


def _callable(fun, what):
    if fun is not None and not callable(fun):
        raise TypeError(f"{what} must be callable, got {fun!r}")
    return fun


def _batch_value(functions):
    if functions is None or functions is True:
        return functions
    upd, out = functions
    return (upd, out)


def _declare(sys, attr, legacy, value, setter):
    """Set a declaration: an attribute of a Block; on another block, for
    this release, stored on the object with a DeprecationWarning."""
    if isinstance(sys, Block):
        setattr(sys, attr, value)
    else:
        warnings.warn(f"{setter} on a plain python-control block stores the "
                      f"declaration on the object, which is deprecated; "
                      f"make the block with iictrl.Block (or "
                      f"iictrl.fast_nlsys) and pass {attr}=",
                      DeprecationWarning, stacklevel=3)
        setattr(sys, legacy, value)
    return sys


def _declared(sys, attr, legacy):
    if isinstance(sys, Block):
        return getattr(sys, attr)
    return getattr(sys, legacy, None)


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
    return _declare(sys, "kernel", _KERNEL, _callable(factory, "factory"),
                    "set_kernel")


def block_kernel(sys):
    """The kernel factory of a block (see :func:`set_kernel`), or None."""
    return _declared(sys, "kernel", _KERNEL)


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
    return _declare(sys, "param_check", _PCHECK, _callable(check, "check"),
                    "set_param_check")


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
        check = _declared(b, "param_check", _PCHECK)
        if check is None:
            continue
        try:
            check(merged[b.name])
        except (TypeError, ValueError) as exc:
            raise type(exc)(f"{where} of block '{b.name}': {exc}") from None
    return merged


def set_feedthrough(sys: ct.NonlinearIOSystem,
                    feedthrough: bool) -> ct.NonlinearIOSystem:
    """Declare whether the outputs of `sys` depend directly on its inputs."""
    return _declare(sys, "feedthrough", _ATTR, bool(feedthrough),
                    "set_feedthrough")


def has_feedthrough(sys):
    """True unless `sys` is known to have outputs independent of inputs."""
    flag = _declared(sys, "feedthrough", _ATTR)
    if flag is not None:
        return flag
    if isinstance(sys, ct.StateSpace):
        return bool(np.any(sys.D))
    return True


def set_batch(sys: ct.NonlinearIOSystem,
              functions: bool | tuple = True) -> ct.NonlinearIOSystem:
    """Declare that a block can be evaluated for a batch of cases at once.

    The compiled simulation path (:mod:`iictrl.backends.compiled`) then calls
    the block once per right-hand side for all N cases, with states of shape
    (nstates, N) and inputs of shape (ninputs, N), and expects (nstates, N) and
    (noutputs, N) back; parameter values may be arrays of shape (N,) (one value
    per case). Blocks without the declaration are evaluated case by case (the
    safe path).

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
    return _declare(sys, "batch", _BATCH, _batch_value(functions),
                    "set_batch")


def batch_functions(sys):
    """The batch (update, output) pair of a block, or None (see
    :func:`set_batch`)."""
    flag = _declared(sys, "batch", _BATCH)
    if flag is None:
        return None
    if flag is True:
        return (getattr(sys, "updfcn", None), getattr(sys, "outfcn", None))
    return flag


class _Mat:
    """A matrix applied to X (n,) or a batch X (n, N) as A @ X, summed
    column by column in a fixed order, so that every case gives the same
    bits alone and in a batch (BLAS picks its kernels, and FMA use, by
    shape)."""

    def __init__(self, A):
        self.A = np.asarray(A, float)
        self.cols = [(j, self.A[:, j:j + 1]) for j in
                     np.flatnonzero(np.any(self.A != 0, axis=0))]

    def __call__(self, X):
        X2 = X[:, None] if X.ndim == 1 else X
        acc = np.zeros((self.A.shape[0], X2.shape[1]))
        for j, col in self.cols:
            acc = acc + col * X2[j]
        return acc[:, 0] if X.ndim == 1 else acc


class _Block:
    """One block of a :class:`Walk`: its slices, its wiring as a gather
    from Z = [block outputs; external inputs; 0], and its functions for
    one case (1-D arrays) or a batch (a trailing case axis)."""

    def __init__(self, sys, isl, osl, ssl, cmap, imap, nout, zero):
        self.sys = sys
        self.name = sys.name
        self.isl, self.osl, self.ssl = isl, osl, ssl
        self.nstates = sys.nstates
        self.noutputs = sys.noutputs
        rows = cmap.shape[0]
        src = np.full(rows, zero)
        gain = np.ones(rows)
        simple = True
        for r in range(rows):
            c = np.flatnonzero(cmap[r])
            i = np.flatnonzero(imap[r])
            if len(c) + len(i) > 1:
                simple = False
                break
            if len(c):
                src[r], gain[r] = c[0], cmap[r, c[0]]
            elif len(i):
                src[r], gain[r] = nout + i[0], imap[r, i[0]]
        #: the gather (None when an input sums several signals: then
        #: ``M`` applies the block's rows of [connect_map, input_map, 0])
        self.src = src if simple else None
        self.gain1 = None if not simple or np.all(gain == 1.0) else gain
        self.gain = None if self.gain1 is None else gain[:, None]
        self.M = None if simple else _Mat(np.hstack(
            [cmap, imap, np.zeros((rows, 1))]))
        if isinstance(sys, ct.StateSpace):
            self.kind = "ss"
            self.A, self.B = np.asarray(sys.A), np.asarray(sys.B)
            self.C, self.D = np.asarray(sys.C), np.asarray(sys.D)
            self.mA, self.mB = _Mat(self.A), _Mat(self.B)
            self.mC, self.mD = _Mat(self.C), _Mat(self.D)
            self.batch = True
        elif isinstance(sys, ct.NonlinearIOSystem):
            self.kind = "nl"
            self.params = dict(getattr(sys, "params", {}) or {})
            pair = batch_functions(sys)
            self.batch = pair is not None
            self.upd = pair[0] if pair else sys.updfcn
            self.out = pair[1] if pair else sys.outfcn
            self.upd1, self.out1 = sys.updfcn, sys.outfcn
        else:
            raise TypeError(f"block '{sys.name}' of type "
                            f"{type(sys).__name__} cannot be compiled")

    def inputs(self, Z):
        """The block's inputs from Z (one case or a batch)."""
        if self.src is None:
            return self.M(Z)
        u = Z[self.src]
        if self.gain1 is None:
            return u
        return (self.gain1 if Z.ndim == 1 else self.gain) * u

    def output(self, t, x, u, params):
        """The block's outputs: its own functions with `params`; x and u
        1-D (one case) or with a trailing case axis."""
        if x.ndim == 1:
            if self.kind == "ss":
                return self.C @ x + self.D @ u
            return x if self.out1 is None else self.out1(t, x, u, params)
        if self.kind == "ss":
            return self.mC(x) + self.mD(u)
        if self.out is None:
            return x
        return self._batch(self.out, self.out1, t, x, u, params,
                           self.noutputs)

    def update(self, t, x, u, params):
        """The block's derivative (shapes as :meth:`output`)."""
        if x.ndim == 1:
            if self.kind == "ss":
                return self.A @ x + self.B @ u
            return self.upd1(t, x, u, params)
        if self.kind == "ss":
            return self.mA(x) + self.mB(u)
        return self._batch(self.upd, self.upd1, t, x, u, params,
                           self.nstates)

    def _batch(self, fun, fun1, t, x, u, params, rows):
        if self.batch:
            return np.asarray(fun(t, x, u, params), float).reshape(
                rows, u.shape[1])
        # the safe path: one case at a time
        n = u.shape[1]
        out = np.empty((rows, n))
        for k in range(n):
            out[:, k] = np.reshape(fun1(t, x[:, k], u[:, k], params), -1)
        return out


class Walk:
    """The evaluation of an interconnection in dependency order, written
    once: python-control's path (:class:`OrderedInterconnectedSystem`),
    the compiled numpy path (one case or a batch) and the source the numba
    backend generates (from the same gathers) all walk these blocks.

    Attributes
    ----------
    blocks : list of _Block
        In evaluation order (no feedthrough first, then topological).
    nout : int
        Number of block outputs (the first rows of Z).
    nin : int
        External inputs of the interconnection (the next rows).
    nz : int
        Rows of Z = [block outputs; external inputs; 0].
    nulist : int
        Number of block inputs (python-control's ``ulist``).
    """

    def __init__(self, plan, nout, nin):
        zero = nout + nin
        self.blocks = [_Block(blk, isl, osl, ssl, cmap, imap, nout, zero)
                       for blk, isl, osl, ssl, cmap, imap in plan]
        self.dynamic = [b for b in self.blocks if b.nstates]
        self.nout, self.nin, self.nz = nout, nin, nout + nin + 1
        self.nulist = sum(b.sys.ninputs for b in self.blocks)

    def signals(self, t, x, u, params=None):
        """Z at (t, x, u): x (nstates,) and u (nin,), or both with a
        trailing case axis. Each block is evaluated by its own functions
        with ``params[name]`` (``{block name: parameters}``), or, with
        `params` None, as python-control evaluates it (one case; its
        parameters as python-control set them). The signals start at 0: a
        block without feedthrough is evaluated before the blocks it
        reads."""
        Z = np.zeros((self.nz,) + x.shape[1:])
        Z[self.nout:self.nout + self.nin] = u
        if params is None:
            for b in self.blocks:
                Z[b.osl] = np.reshape(b.sys._out(t, x[b.ssl], b.inputs(Z)),
                                      -1)
            return Z
        for b in self.blocks:
            Z[b.osl] = b.output(t, x[b.ssl], b.inputs(Z), params.get(b.name))
        return Z

    def block_inputs(self, Z):
        """Every block's inputs from Z, in the subsystems' order
        (python-control's ``ulist``; a block evaluated early reads its
        final inputs here)."""
        ulist = np.empty((self.nulist,) + Z.shape[1:])
        for b in self.blocks:
            ulist[b.isl] = b.inputs(Z)
        return ulist

    def derivative(self, t, x, Z, params):
        """dx/dt from the signals Z, each block's own functions with
        ``params[name]``."""
        dx = np.empty(x.shape)
        for b in self.dynamic:
            dx[b.ssl] = b.update(t, x[b.ssl], b.inputs(Z), params.get(b.name))
        return dx

    def input_gather(self):
        """``(src, gain)``: ulist as ``Z[src] * gain`` (None when an input
        sums several signals)."""
        if any(b.src is None for b in self.blocks):
            return None
        src = np.zeros(self.nulist, np.int64)
        gain = np.ones(self.nulist)
        for b in self.blocks:
            src[b.isl] = b.src
            if b.gain1 is not None:
                gain[b.isl] = b.gain1
        return src, gain


class OrderedInterconnectedSystem(ct.InterconnectedSystem):
    """InterconnectedSystem evaluated block by block in dependency order.

    Parameters
    ----------
    sys : InterconnectedSystem
        An interconnection (for example from `control.interconnect`): the
        new system has its blocks, signal names, parameters and connection
        maps (through python-control's constructor and its public
        ``set_connect_map``, ``set_input_map``, ``set_output_map``); `sys`
        is not changed. It behaves like its parent class everywhere except
        in the evaluation order.

    Raises
    ------
    ValueError
        An algebraic loop among blocks with direct feedthrough.
    """

    def __init__(self, sys):
        if not isinstance(sys, ct.InterconnectedSystem) or isinstance(
                sys, ct.StateSpace):
            raise TypeError(f"sys must be a nonlinear InterconnectedSystem, "
                            f"got {type(sys).__name__}")
        super().__init__(
            sys.syslist, params=dict(sys.params), warn_duplicate=False,
            connection_type=getattr(sys, "connection_type", None),
            inputs=list(sys.input_labels), outputs=list(sys.output_labels),
            states=list(sys.state_labels), name=sys.name, dt=sys.dt)
        self.set_connect_map(sys.connect_map)
        self.set_input_map(sys.input_map)
        self.set_output_map(sys.output_map)
        self.syslist_index = dict(sys.syslist_index)
        #: How :func:`~iictrl.wiring.closed_loop` wired the loop (aliases,
        #: external inputs, cut, input defaults), for analysis that
        #: rebuilds it (frozen or broken loops); None for other systems.
        self.wiring = getattr(sys, "wiring", None)
        self._order = None
        self._plan()

    # python-control's update and output functions of an interconnection
    # are closures made in its __init__ (they cannot be pickled), and the
    # plan holds views of the maps: a pickle keeps the rest, and loading
    # makes the closures and the plan anew (see _rebuild_ordered)
    _NOT_PICKLED = ("updfcn", "outfcn", "_order", "walk")

    def __reduce__(self):
        state = {k: v for k, v in self.__dict__.items()
                 if k not in self._NOT_PICKLED}
        return _rebuild_ordered, (type(self), state)

    def _plan(self):
        plan = self._order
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
        self._order = plan
        self.walk = Walk(plan, self.connect_map.shape[1],
                         self.input_map.shape[1])
        return plan

    def _compute_static_io(self, t, x, u):
        # python-control's contract: (ulist, [block outputs; ulist])
        walk = self.walk
        Z = walk.signals(t, np.asarray(x, float), np.asarray(u, float))
        ulist = walk.block_inputs(Z)
        return ulist, np.concatenate([Z[:walk.nout], ulist])


def _rebuild_ordered(cls, state):
    """An :class:`OrderedInterconnectedSystem` (or subclass `cls`) from its
    pickled attributes `state`: python-control's constructor makes the
    update and output closures for the new object, then every attribute
    is the pickled one and the plan is made again."""
    obj = cls.__new__(cls)
    ct.InterconnectedSystem.__init__(
        obj, state["syslist"], warn_duplicate=False, name=state["name"],
        inputs=list(state["input_index"]),
        outputs=list(state["output_index"]),
        states=list(state["state_index"]), dt=state["dt"])
    obj.__dict__.update(state)
    obj._order = None
    obj._plan()
    return obj


def order_system(sys):
    """The :class:`OrderedInterconnectedSystem` of an InterconnectedSystem.

    Returns a new system (`sys` is not changed), or `sys` itself when it
    is ordered already or linear (a `LinearICSystem`: python-control holds
    the exact (A, B, C, D) of the interconnection; nothing to reorder).
    The evaluation plan is checked at once, so an algebraic loop raises
    ValueError here.
    """
    if not isinstance(sys, ct.InterconnectedSystem):
        raise TypeError(f"sys must be an InterconnectedSystem, got "
                        f"{type(sys).__name__}")
    if isinstance(sys, (ct.StateSpace, OrderedInterconnectedSystem)):
        return sys
    return OrderedInterconnectedSystem(sys)
