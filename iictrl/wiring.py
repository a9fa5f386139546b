"""Wiring iictrl blocks into a closed loop by signal name.

:func:`closed_loop` connects every block input to the block output of the
same name (after optional aliases), exposes the remaining inputs as inputs
of the closed loop, and calls `control.interconnect` with the explicit
connection list, so that a missing or doubly-driven signal is an error
rather than a silent zero.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import control as ct

from .backends.ordered import order_system
from ._validate import as_real_array, signal_names
from .backstepping import find_law

__all__ = ["closed_loop", "rebuild", "initial_state", "rest_state",
           "check_param_collisions", "input_defaults"]


def check_param_collisions(blocks: Sequence[ct.InputOutputSystem]) -> None:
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


def closed_loop(blocks: Sequence[ct.InputOutputSystem],
                aliases: Mapping[str, str] | None = None,
                inputs: Sequence[str] | None = None,
                outputs: Sequence[str] | None = None,
                name: str = "closed_loop", cut: Mapping | None = None,
                defaults: Mapping[str, float] | None = None,
                **kwargs) -> ct.InterconnectedSystem:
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
        Both sides must exist (ValueError listing near matches).
    inputs : list of str, optional
        The external inputs of the closed loop, in order: the block inputs
        that no block output drives (after `aliases`). A block input that
        no block drives and that is not listed is a wiring mistake (an
        open loop), and raises ValueError naming it; so does a listed name
        that drives nothing. Default None: no external inputs.
    defaults : dict, optional
        ``{external input: value}``: inputs that :func:`iictrl.simulate`
        may fill with this constant when the caller leaves them out of
        `U` (for example a disturbance that is usually 0). An input
        without a default must be given.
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
        An `InterconnectedSystem` with inputs and outputs named by their signal
        names, whose signals are resolved in one pass in dependency order (see
        :mod:`iictrl.backends.ordered`); a loop of blocks with direct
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
    ...      iictrl.mds_plant()], aliases={'mds.u': 'u_c'},
    ...     inputs=['u_cd', 'Delta'], defaults={'Delta': 0.0})
    >>> loop.input_labels, loop.output_labels
    (['u_cd', 'Delta'], ['u_c', 'u_c_dot', 'x1', 'x2'])

    A misspelt block name in an alias would leave the plant's input
    undriven, an open loop; it is an error instead:

    >>> iictrl.closed_loop(  # doctest: +ELLIPSIS
    ...     [iictrl.command_filter('u_cd', 40, lower=-3, upper=3, rate=30),
    ...      iictrl.mds_plant()], aliases={'mdss.u': 'u_c'},
    ...     inputs=['u_cd', 'Delta'])
    Traceback (most recent call last):
    ...
    ValueError: aliases: 'mdss.u' is not a block input (did you mean ...
    """
    blocks = list(blocks)
    names = [b.name for b in blocks]
    if len(set(names)) != len(names):
        raise ValueError(f"block names must be unique, got {names}")
    check_param_collisions(blocks)
    source = _output_sources(blocks)
    aliases, cut = _checked_aliases(blocks, source, aliases, cut)
    connections, external = _connections(blocks, source, aliases, cut)
    listed = [] if inputs is None else list(signal_names(inputs, "inputs"))
    inputs = listed + [c for c in dict.fromkeys(cut.values())
                       if c not in listed]
    _check_external(external, inputs)
    defaults = _checked_defaults(defaults, inputs)
    if outputs is None:
        outputs = [sig for blk in blocks for sig in blk.output_labels]
    unknown = [s for s in outputs if s not in source]
    if unknown:
        raise ValueError(f"outputs {unknown} are not outputs of any block")
    # (an empty list would be python-control's "one connection": [[]])
    sys = order_system(ct.interconnect(
        blocks, connections=connections or False,
        inplist=[external[s] for s in inputs], inputs=inputs,
        outlist=[f"{source[s]}.{s}" for s in outputs], outputs=list(outputs),
        name=name, **kwargs))
    # kept so that analysis can rebuild the same loop (frozen, broken)
    sys.wiring = {"aliases": aliases, "inputs": list(listed), "cut": cut,
                  "defaults": defaults}
    return sys


def _output_sources(blocks):
    """``{signal: name of the block that outputs it}``; a signal output by
    two blocks is an error."""
    source = {}
    for blk in blocks:
        for sig in blk.output_labels:
            if sig in source:
                raise ValueError(f"signal '{sig}' is an output of both "
                                 f"'{source[sig]}' and '{blk.name}'")
            source[sig] = blk.name
    return source


def _checked_aliases(blocks, source, aliases, cut):
    """`aliases` and `cut` as dicts, every name in them checked."""
    aliases, cut = dict(aliases or {}), dict(cut or {})
    known_inputs = [f"{b.name}.{i}" for b in blocks for i in b.input_labels]
    bare_inputs = sorted({i for b in blocks for i in b.input_labels})
    for key, sig in aliases.items():
        if not isinstance(key, str) or not (
                key in known_inputs if "." in key else key in bare_inputs):
            raise ValueError(f"aliases: {key!r} is not a block input"
                             f"{_near(key, known_inputs + bare_inputs)}")
        if sig not in source:
            raise ValueError(f"aliases[{key!r}] = {sig!r} is not an output "
                             f"of any block{_near(sig, list(source))}")
    for key in cut:
        if key not in known_inputs:
            raise ValueError(f"cut: {key!r} is not a block input"
                             f"{_near(key, known_inputs)}")
    for ext in cut.values():
        if ext in source:
            raise ValueError(f"cut: external name {ext!r} is already a "
                             f"block output")
    return aliases, cut


def _connections(blocks, source, aliases, cut):
    """python-control's connection list, and ``{external signal: block
    inputs it drives}`` for the inputs no block output drives."""
    connections, external = [], {}
    for blk in blocks:
        for inp in blk.input_labels:
            key = f"{blk.name}.{inp}"
            if key in cut:
                external.setdefault(cut[key], []).append(key)
                continue
            sig = aliases.get(key, aliases.get(inp, inp))
            if sig in source:
                connections.append([key, f"{source[sig]}.{sig}"])
            else:
                external.setdefault(sig, []).append(key)
    return connections, external


def _check_external(external, inputs):
    """Every undriven block input is an external input, and every external
    input drives one: no silently open loop."""
    missing = [s for s in external if s not in inputs]
    if missing:
        where = [k for s in missing for k in external[s]]
        raise ValueError(
            f"block input(s) {where} are driven by no block output: the "
            f"loop would be open there. Connect them (aliases={{...}}) or "
            f"make them external inputs by listing them: inputs="
            f"{inputs + missing}")
    unused = [s for s in inputs if s not in external]
    if unused:
        raise ValueError(f"inputs {unused} drive no block input")


def _checked_defaults(defaults, inputs):
    defaults = dict(defaults or {})
    for key, val in defaults.items():
        if key not in inputs:
            raise ValueError(f"defaults: {key!r} is not an external input "
                             f"(inputs are {inputs})")
        defaults[key] = float(as_real_array(val, f"defaults[{key!r}]"))
    return defaults


def rebuild(base, blocks, aliases=None, inputs=(), cut=None, name=None,
            defaults=None):
    """A loop like `base` (made by :func:`closed_loop`) with other blocks.

    Keeps the wiring of `base` (aliases, external inputs, input defaults)
    and adds to it: `aliases` and `defaults` are merged into the base's,
    `inputs` are appended to its external inputs, and `cut` breaks the
    new loop (see :func:`closed_loop`).

    Parameters
    ----------
    base : InterconnectedSystem
        A loop returned by :func:`closed_loop`.
    blocks : sequence of InputOutputSystem
        The blocks of the new loop.
    name : str, optional
        Default: the base's name.

    Returns
    -------
    OrderedInterconnectedSystem
    """
    wiring = getattr(base, "wiring", None)
    if wiring is None:
        raise ValueError(f"base: '{base.name}' was not made by closed_loop")
    al = {**wiring["aliases"], **(aliases or {})}
    return closed_loop(blocks, aliases=al,
                       inputs=list(wiring["inputs"]) + list(inputs),
                       cut=cut, name=name or base.name,
                       defaults={**wiring.get("defaults", {}),
                                 **(defaults or {})})


def rest_state(blk, u):
    """States of a linear block at rest on the constant input `u`:
    x = −A⁻¹B u (a Padé delay, for example, holding its input).

    Parameters
    ----------
    blk : StateSpace
        A block with an invertible A.
    u : float or array_like
        The held input(s), in the block's input order [their units].

    Returns
    -------
    ndarray
        By ``blk.state_labels``.
    """
    A, B = np.asarray(blk.A), np.asarray(blk.B)
    return -np.linalg.solve(A, B) @ np.atleast_1d(np.asarray(u, float))


def _near(name, candidates):
    """' (did you mean [...]?)' for the close matches of `name`, or ''."""
    import difflib
    near = difflib.get_close_matches(str(name), candidates, n=3, cutoff=0.6)
    return f" (did you mean {near}?)" if near else ""


def input_defaults(sys):
    """``{input: value}`` an input may default to in
    :func:`iictrl.simulate` (``closed_loop(..., defaults=...)``); empty for
    systems not built by :func:`closed_loop`."""
    src = getattr(sys, "system", sys)        # a CompiledSystem's source
    wiring = getattr(src, "wiring", None) or {}
    return dict(wiring.get("defaults", {}))


def initial_state(sys: ct.InputOutputSystem,
                  values: Mapping[str, float] | None = None) -> np.ndarray:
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
