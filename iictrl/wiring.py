"""Wiring iictrl blocks into a closed loop by signal name.

:func:`closed_loop` connects every block input to the block output of the
same name (after optional aliases), exposes the remaining inputs as inputs
of the closed loop, and calls `control.interconnect` with the explicit
connection list, so that a missing or doubly-driven signal is an error
rather than a silent zero.
"""

import numpy as np
import control as ct

from ._ordered import order_system
from .backstepping import find_law

__all__ = ["closed_loop", "initial_state", "check_param_collisions"]


def check_param_collisions(blocks):
    """Raise ValueError if two blocks define the same `params` key.

    `control.interconnect` merges every block's `params` into one flat
    dict, so a shared key would silently give both blocks one value.
    """
    owner = {}
    for blk in blocks:
        for key in getattr(blk, "params", {}) or {}:
            if key in owner:
                raise ValueError(
                    f"blocks '{owner[key]}' and '{blk.name}' both define the "
                    f"parameter '{key}'; interconnect would merge them into "
                    f"one value; rename one of them")
            owner[key] = blk.name


def closed_loop(blocks, aliases=None, inputs=None, outputs=None,
                name="closed_loop", cut=None, **kwargs):
    """Interconnect blocks by signal name and return the closed loop.

    Parameters
    ----------
    blocks : sequence of InputOutputSystem
        Plant, command filters, prefilter, controller, ... Block names must
        be unique and no signal may be the output of two blocks.
    aliases : dict, optional
        ``{input: signal}`` to drive a block input from a differently named
        signal; `input` is ``'block.input'`` or just ``'input'`` (every
        block's input of that name). For example ``{'mds.u': 'u_c'}``.
    inputs : list of str, optional
        Expected external inputs of the closed loop. Default: every block
        input no block output drives. If given, an undriven input not in
        the list raises ValueError (a wiring mistake), and the closed-loop
        inputs are in this order.
    outputs : list of str, optional
        Signals to expose as outputs (default: every block output, in block
        order).
    name : str, optional
        Name of the closed-loop system.
    cut : dict, optional
        ``{'block.input': 'external_name'}``: drive these block inputs
        from new external inputs instead of their usual signal (a broken
        loop, for loop transfer functions); the external names are added
        to `inputs` when `inputs` is given.
    **kwargs
        Passed on to `control.interconnect` (for example `params`).

    Returns
    -------
    OrderedInterconnectedSystem
        An `InterconnectedSystem` with inputs and outputs named by their
        signal names, whose signals are resolved in one pass in dependency
        order (see :mod:`iictrl._ordered`); a loop of blocks with direct
        feedthrough raises ValueError.

    Examples
    --------
    A plant driven through a command filter::

        Delta ------------------------+
                                      v
        u_cd --> [u_filter] -- u_c --> [mds] --> x1, x2

    >>> import iictrl
    >>> loop = iictrl.closed_loop(
    ...     [iictrl.command_filter('u_cd', 40, lower=-3, upper=3, rate=30),
    ...      iictrl.mds_plant()], aliases={'mds.u': 'u_c'})
    >>> loop.input_labels, loop.output_labels
    (['u_cd', 'Delta'], ['u_c', 'u_c_dot', 'x1', 'x2'])
    """
    blocks = list(blocks)
    names = [b.name for b in blocks]
    if len(set(names)) != len(names):
        raise ValueError(f"block names must be unique, got {names}")
    check_param_collisions(blocks)
    aliases = dict(aliases or {})
    source = {}
    for blk in blocks:
        for sig in blk.output_labels:
            if sig in source:
                raise ValueError(f"signal '{sig}' is an output of both "
                                 f"'{source[sig]}' and '{blk.name}'")
            source[sig] = blk.name
    for key, sig in aliases.items():
        if sig not in source:
            raise ValueError(f"aliases[{key!r}] = {sig!r} is not an output "
                             f"of any block")
    cut = dict(cut or {})
    known_inputs = {f"{b.name}.{i}" for b in blocks for i in b.input_labels}
    bad = [k for k in cut if k not in known_inputs]
    if bad:
        raise ValueError(f"cut: unknown block input(s) {bad}")
    for ext in cut.values():
        if ext in source:
            raise ValueError(f"cut: external name {ext!r} is already a "
                             f"block output")
    connections, external = [], {}
    for blk in blocks:
        for inp in blk.input_labels:
            key = f"{blk.name}.{inp}"
            if key in cut:
                external.setdefault(cut[key], []).append(key)
                continue
            sig = aliases.get(key, aliases.get(inp, inp))
            if sig in source:
                connections.append([f"{blk.name}.{inp}",
                                    f"{source[sig]}.{sig}"])
            else:
                external.setdefault(sig, []).append(f"{blk.name}.{inp}")
    if inputs is None:
        inputs = list(external)
    else:
        inputs = list(inputs) + [c for c in dict.fromkeys(cut.values())
                                 if c not in inputs]
        missing = [s for s in external if s not in inputs]
        if missing:
            raise ValueError(
                f"block inputs {missing} are driven by no block output and "
                f"are not listed in inputs={inputs}; connect them or list "
                f"them")
        unused = [s for s in inputs if s not in external]
        if unused:
            raise ValueError(f"inputs {unused} drive no block input")
    if outputs is None:
        outputs = [sig for blk in blocks for sig in blk.output_labels]
    unknown = [s for s in outputs if s not in source]
    if unknown:
        raise ValueError(f"outputs {unknown} are not outputs of any block")
    sys = ct.interconnect(
        blocks, connections=connections,
        inplist=[external[s] for s in inputs], inputs=inputs,
        outlist=[f"{source[s]}.{s}" for s in outputs], outputs=list(outputs),
        name=name, **kwargs)
    sys = order_system(sys)
    # kept so that analysis can rebuild the same loop (frozen, broken)
    sys._iictrl_wiring = {"aliases": aliases, "inputs": list(inputs),
                          "cut": cut}
    return sys


def initial_state(sys, values=None):
    """Initial state vector of a closed loop, by name.

    Every block starts at zero except controllers made by
    :func:`~iictrl.backstepping.ii_controller`, which start at their θ̂(0).

    Parameters
    ----------
    sys : InterconnectedSystem or NonlinearIOSystem
        The system.
    values : dict, optional
        Overrides ``{state label: value}`` with labels as in
        ``sys.state_labels`` (for example ``'mds_x1'``), or
        ``'block.state'``.

    Returns
    -------
    ndarray
        Initial state, ordered as ``sys.state_labels``.

    Examples
    --------
    >>> import iictrl
    >>> from iictrl.studies.mds import mds_closed_loop
    >>> loop = mds_closed_loop('sigma')
    >>> x0 = iictrl.initial_state(loop, {'mds.x1': 0.25})
    >>> float(x0[loop.state_labels.index('mds_x1')])
    0.25
    >>> float(x0[loop.state_labels.index('ctrl_thetahat_inv_m')])
    2.0
    """
    labels = list(sys.state_labels)
    x0 = np.zeros(len(labels))
    delim = ct.config.defaults["iosys.state_name_delim"]
    blocks = getattr(sys, "syslist", None)
    if blocks is None:
        blocks, prefixes = [sys], [""]
    else:
        prefixes = [blk.name + delim for blk in blocks]
    dotted = {}
    for blk, pre in zip(blocks, prefixes):
        law = find_law(blk)
        defaults = law.initial_state() if law is not None else {}
        for st in blk.state_labels:
            dotted[f"{blk.name}.{st}"] = pre + st
            if st in defaults:
                x0[labels.index(pre + st)] = defaults[st]
    for key, val in (values or {}).items():
        label = dotted.get(key, key)
        if label not in labels:
            raise ValueError(f"values: unknown state {key!r}; states are "
                             f"{labels}")
        x0[labels.index(label)] = float(val)
    return x0
