"""Faults at any named signal of any loop.

A fault is a description (:class:`Stuck`, :class:`LossOfEffectiveness`,
:class:`Delay`, :class:`Noise`, :class:`RateLimit`) that
:func:`inject_faults` applies to a loop made by
:func:`~iictrl.wiring.closed_loop`. Each signal fault inserts one block
between a signal and the block inputs that read it:

* ``target='v_act'`` (a signal name): every block input reading
  ``v_act`` reads the faulty signal instead (an actuator output, say,
  seen wrong by the plant *and* by the controller's measurement);
* ``target='arm.v'`` (``'block.input'``): only that input does (the
  plant's input, the controller still measuring the healthy signal).

The faulty signal is a new output of the loop, named after the signal
and the fault (``v_act_stuck``, ``v_act_scaled``, ``v_act_delayed``,
``v_act_noisy``), so that it can be plotted and used in campaign metrics;
faults at one target chain in the order given. A :class:`RateLimit`
replaces a command filter by the same filter with another rate limit.

The fault blocks are written once, as kernels of
:func:`~iictrl.fastsys.fast_nlsys` (time windows are products of
comparisons, no branches): the faulty loop runs on every backend, pickles,
and goes to campaign workers like any loop. The fault scenarios of the
paper's hypersonic-vehicle study (:mod:`iictrl.studies.faults`) are that
vehicle's own (steps of its aerodynamic coefficients, its actuator's
position state held); they keep their implementation, and their stores.

Examples
--------
The plant input of a loop stuck at its value at t = 2 s, for 1 s:

>>> import iictrl
>>> loop = iictrl.closed_loop(
...     [iictrl.command_filter('u_cd', 40, lower=-3, upper=3, rate=30),
...      iictrl.mds_plant()], aliases={'mds.u': 'u_c'},
...     inputs=['u_cd', 'Delta'], defaults={'Delta': 0.0})
>>> faulty = iictrl.inject_faults(loop, iictrl.Stuck('mds.u', 2.0, 3.0))
>>> faulty.output_labels[-1]
'u_c_stuck'
"""

import math
from collections.abc import Sequence

import control as ct
import numpy as np
from numpy.typing import ArrayLike

from .fastsys import fast_nlsys

__all__ = ["Fault", "Stuck", "LossOfEffectiveness", "Delay", "Noise",
           "RateLimit", "WhiteNoise", "inject_faults", "fault_inputs"]


def _time(value, name, allow_inf=False):
    """A time [s] >= 0, finite unless `allow_inf`."""
    if isinstance(value, bool) or not isinstance(value, (int, float,
                                                         np.number)):
        raise TypeError(f"{name} must be a number [s], got {value!r}")
    value = float(value)
    if not (value >= 0 and (math.isfinite(value) or
                            (allow_inf and value == math.inf))):
        raise ValueError(f"{name} must be a finite time >= 0 [s]"
                         f"{' or inf' if allow_inf else ''}, got {value!r}")
    return value


def _positive(value, name, unit):
    if isinstance(value, bool) or not isinstance(value, (int, float,
                                                         np.number)):
        raise TypeError(f"{name} must be a number {unit}, got {value!r}")
    value = float(value)
    if not (value > 0 and math.isfinite(value)):
        raise ValueError(f"{name} must be finite and > 0 {unit}, got "
                         f"{value!r}")
    return value


def _window(start, stop):
    """Kernel parameters of the window start <= t < stop (stop may be
    inf: then ``ends`` is 0 and ``stop`` unused)."""
    if not stop > start:
        raise ValueError(f"stop must be > start, got start={start!r}, "
                         f"stop={stop!r} [s]")
    ends = math.isfinite(stop)
    return {"start": start, "stop": stop if ends else start,
            "ends": 1.0 if ends else 0.0}


def _on(t, p):
    """1.0 inside the fault's window, 0.0 outside (no branch)."""
    return (t >= p.start) * (1.0 - (t >= p.stop) * p.ends)


# -- the fault blocks' kernels (module level: they pickle by name) ---------

def _stuck_at_output(t, x, u, p):
    w = _on(t, p)
    return np.array([w * p.value + (1.0 - w) * u[0]])


def _stuck_hold_update(t, x, u, p):
    # outside the window the state tracks the signal; inside it holds
    return np.array([(1.0 - _on(t, p)) * p.track * (u[0] - x[0])])


def _stuck_hold_output(t, x, u, p):
    w = _on(t, p)
    return np.array([w * x[0] + (1.0 - w) * u[0]])


def _scaled_output(t, x, u, p):
    return np.array([u[0] * (1.0 + _on(t, p) * (p.factor - 1.0))])


def _delay_update(t, x, u, p):
    e = u[0] - p.u0
    n = len(x)
    return np.array([sum(p.A[i, j] * x[j] for j in range(n)) + p.B[i] * e
                     for i in range(n)])


def _delay_output(t, x, u, p):
    return np.array([sum(p.C[j] * x[j] for j in range(len(x)))
                     + p.D * (u[0] - p.u0) + p.u0])


def _noisy_output(t, x, u, p):
    return np.array([u[0] + u[1]])


class Fault:
    """A fault of a loop (base class; see :func:`inject_faults`).

    Parameters
    ----------
    target : str
        A signal name (every block input reading it is faulted) or
        ``'block.input'`` (that input only).
    """

    #: suffix of the faulty signal's name
    suffix = "faulty"

    def __init__(self, target):
        if not isinstance(target, str) or not target:
            raise TypeError(f"target must be a signal name or "
                            f"'block.input', got {target!r}")
        self.target = target

    def block(self, signal, output, name):
        """The fault block: input `signal`, output `output` (the faulty
        signal), named `name`."""
        raise NotImplementedError

    def inputs(self):
        """``{external input: f(T, rng)}`` the fault adds to the loop
        (noise); empty for the others."""
        return {}

    def describe(self):
        """A one-line description with units."""
        raise NotImplementedError

    def __repr__(self):
        return f"{type(self).__name__}({self.describe()})"


class Stuck(Fault):
    """The signal stuck for start <= t < stop.

    Parameters
    ----------
    target : str
        Signal or ``'block.input'`` (see :class:`Fault`).
    start : float
        Onset [s], >= 0.
    stop : float, optional
        End [s], > start; default inf (stuck for good).
    value : float, optional
        The value it sticks at [the signal's unit]. Default: the value it
        had at the onset, held by a tracker state of bandwidth `track`
        (the signal low-passed at `track`, so it lags a fast signal by
        about 1/track s).
    track : float, optional
        Bandwidth of that tracker [1/s], > 0 (default 200). Its eigenvalue
        −track bounds the RK4 step of fixed-step runs (|λ|·dt <= 2.5).
    """

    suffix = "stuck"

    def __init__(self, target, start, stop=math.inf, value=None,
                 track=200.0):
        super().__init__(target)
        self.start = _time(start, "start")
        self.stop = _time(stop, "stop", allow_inf=True)
        self.window = _window(self.start, self.stop)
        if value is not None:
            value = float(np.asarray(value, float))
            if not math.isfinite(value):
                raise ValueError(f"value must be finite, got {value!r}")
        self.value = value
        self.track = _positive(track, "track", "[1/s]")

    def block(self, signal, output, name):
        if self.value is not None:
            return fast_nlsys(None, _stuck_at_output, inputs=[signal],
                              outputs=[output], name=name,
                              params={**self.window, "value": self.value})
        return fast_nlsys(_stuck_hold_update, _stuck_hold_output,
                          states=[f"{output}_held"], inputs=[signal],
                          outputs=[output], name=name,
                          params={**self.window, "track": self.track})

    def describe(self):
        at = "its onset value" if self.value is None else f"{self.value:g}"
        return (f"{self.target!r} stuck at {at} for {self.start:g} <= t < "
                f"{self.stop:g} s")


class LossOfEffectiveness(Fault):
    """The signal scaled by `factor` for start <= t < stop.

    Parameters
    ----------
    target : str
        Signal or ``'block.input'`` (see :class:`Fault`).
    factor : float
        Remaining effectiveness, 0 <= factor <= 1 (0.6: a 40 % loss; 0: a
        dead channel).
    start : float, optional
        Onset [s], >= 0 (default 0).
    stop : float, optional
        End [s], > start; default inf.
    """

    suffix = "scaled"

    def __init__(self, target, factor, start=0.0, stop=math.inf):
        super().__init__(target)
        if isinstance(factor, bool) or not isinstance(
                factor, (int, float, np.number)) or not 0 <= factor <= 1:
            raise ValueError(f"factor must be a number in [0, 1], got "
                             f"{factor!r}")
        self.factor = float(factor)
        self.start = _time(start, "start")
        self.stop = _time(stop, "stop", allow_inf=True)
        self.window = _window(self.start, self.stop)

    def block(self, signal, output, name):
        return fast_nlsys(None, _scaled_output, inputs=[signal],
                          outputs=[output], name=name,
                          params={**self.window, "factor": self.factor})

    def describe(self):
        return (f"{self.target!r} × {self.factor:g} for {self.start:g} <= "
                f"t < {self.stop:g} s")


class Delay(Fault):
    """A time delay added to the signal (a Padé approximation).

    Parameters
    ----------
    target : str
        Signal or ``'block.input'`` (see :class:`Fault`).
    delay : float
        The delay [s], > 0.
    order : int, optional
        Order of the Padé approximation, 1..10 (default 3; its phase is
        exact to about ω·delay ≈ order).
    initial : float, optional
        The delay line starts at rest on this value [the signal's unit]
        (default 0): set it to the signal's initial value to start
        without a transient.
    """

    suffix = "delayed"

    def __init__(self, target, delay, order=3, initial=0.0):
        super().__init__(target)
        self.delay = _positive(delay, "delay", "[s]")
        if isinstance(order, bool) or not isinstance(
                order, (int, np.integer)) or not 1 <= order <= 10:
            raise ValueError(f"order must be an integer in 1..10, got "
                             f"{order!r}")
        self.order = int(order)
        self.initial = float(initial)
        if not math.isfinite(self.initial):
            raise ValueError(f"initial must be finite, got {initial!r}")

    def block(self, signal, output, name):
        num, den = ct.pade(self.delay, self.order)
        d = ct.ss(ct.tf(num, den))
        # in deviation from rest on `initial` (x = 0 there): x' = A x +
        # B (u − u0), y = C x + D (u − u0) + u0 (the Padé's DC gain is 1)
        return fast_nlsys(_delay_update, _delay_output,
                          states=[f"{output}_{k}" for k in range(d.nstates)],
                          inputs=[signal], outputs=[output], name=name,
                          params={"A": np.asarray(d.A, float),
                                  "B": np.asarray(d.B, float).ravel(),
                                  "C": np.asarray(d.C, float).ravel(),
                                  "D": float(np.asarray(d.D).ravel()[0]),
                                  "u0": self.initial})

    def describe(self):
        return (f"{self.target!r} delayed {self.delay:g} s (Padé order "
                f"{self.order})")


class WhiteNoise:
    """Gaussian noise samples for a campaign or simulation input:
    ``WhiteNoise(std, hold)(T, rng)``, zero mean, standard deviation
    `std` [the signal's unit], one sample per `hold` seconds held
    (default: one per point of `T`)."""

    def __init__(self, std, hold=None):
        self.std = _positive(std, "std", "[the signal's unit]")
        self.hold = None if hold is None else _positive(hold, "hold", "[s]")

    def __call__(self, T, rng):
        T = np.asarray(T, float)
        if self.hold is None:
            return rng.normal(0.0, self.std, len(T))
        k = np.floor((T - T[0]) / self.hold + 1e-9).astype(int)
        return rng.normal(0.0, self.std, int(k[-1]) + 1)[k]

    def __repr__(self):
        return f"WhiteNoise(std={self.std:g}, hold={self.hold})"


class Noise(Fault):
    """Additive noise on the signal, from a new external input
    ``n_<signal>``.

    Parameters
    ----------
    target : str
        Signal or ``'block.input'`` (see :class:`Fault`).
    std : float
        Standard deviation [the signal's unit], > 0: :meth:`inputs` gives
        a :class:`WhiteNoise` of it for the new input.
    hold : float, optional
        Sample-and-hold time of the noise [s] (default: one sample per
        output point).
    """

    suffix = "noisy"

    def __init__(self, target, std, hold=None):
        super().__init__(target)
        self.noise = WhiteNoise(std, hold)
        self.input_name = None           # set by inject_faults

    def block(self, signal, output, name):
        self.input_name = f"n_{output[:-len(self.suffix) - 1]}"
        return fast_nlsys(None, _noisy_output,
                          inputs=[signal, self.input_name], outputs=[output],
                          name=name)

    def inputs(self):
        if self.input_name is None:
            raise RuntimeError("the noise input is named when the fault is "
                               "injected: call inject_faults first")
        return {self.input_name: self.noise}

    def describe(self):
        held = "" if self.noise.hold is None \
            else f", held {self.noise.hold:g} s"
        return f"{self.target!r} + noise of std {self.noise.std:g}{held}"


class RateLimit(Fault):
    """A command filter's rate limit changed (for the whole run).

    Parameters
    ----------
    target : str
        The filter block's name, or one of its output signals (``u_c``).
    rate : float, optional
        The new limit [the command's unit/s], > 0.
    factor : float, optional
        Or: the old limit times `factor` (> 0; 0.5 halves it). Exactly
        one of `rate` and `factor`.
    channel : str, optional
        For a filter of several channels, the input (``'u_cd'``) whose
        limit changes; default every channel.
    """

    def __init__(self, target, rate=None, factor=None, channel=None):
        super().__init__(target)
        if (rate is None) == (factor is None):
            raise ValueError("give exactly one of rate and factor")
        self.rate = None if rate is None else _positive(
            rate, "rate", "[unit/s]")
        self.factor = None if factor is None else _positive(
            factor, "factor", "[-]")
        self.channel = channel

    def replace(self, blk):
        """The filter `blk` with the new rate limit."""
        from .filters import command_filter
        dyn = blk.updfcn
        rate = np.array(dyn.rate, float)
        chans = list(dyn.inputs)
        if self.channel is not None and self.channel not in chans:
            raise ValueError(f"channel {self.channel!r} is not an input of "
                             f"filter '{blk.name}' (inputs {chans})")
        which = [k for k, c in enumerate(chans)
                 if self.channel in (None, c)]
        for k in which:
            rate[k] = self.rate if self.rate is not None \
                else rate[k] * self.factor
        return command_filter(chans, dyn.omega_n, dyn.zeta, dyn.lower,
                              dyn.upper, rate, outputs=blk.output_labels,
                              name=blk.name)

    def describe(self):
        new = f"{self.rate:g}/s" if self.rate is not None \
            else f"× {self.factor:g}"
        return (f"rate limit of {self.target!r}"
                f"{'' if self.channel is None else f' ({self.channel})'} "
                f"{new}")


def _readers(loop, target):
    """(the signal that drives the target, the block inputs reading it)."""
    from .wiring import _near
    wiring = loop.wiring
    aliases = wiring["aliases"]
    keys = {}
    for blk in loop.syslist:
        for inp in blk.input_labels:
            key = f"{blk.name}.{inp}"
            keys[key] = aliases.get(key, aliases.get(inp, inp))
    if target in keys:
        return keys[target], [target]
    readers = [k for k, sig in keys.items() if sig == target]
    if not readers:
        signals = sorted(set(keys.values()) | set(keys))
        raise ValueError(f"target {target!r} is neither a signal that a "
                         f"block reads nor a 'block.input' of the loop"
                         f"{_near(target, signals)}")
    return target, readers


def inject_faults(loop: ct.InterconnectedSystem, *faults: Fault,
                  name: str | None = None) -> ct.InterconnectedSystem:
    """The loop with faults injected.

    Parameters
    ----------
    loop : InterconnectedSystem
        A loop made by :func:`~iictrl.wiring.closed_loop` (or by an
        earlier :func:`inject_faults`).
    *faults : Fault
        :class:`Stuck`, :class:`LossOfEffectiveness`, :class:`Delay`,
        :class:`Noise`, :class:`RateLimit`, applied in order.
    name : str, optional
        Name of the new loop (default the loop's, plus ``'_faulty'``).

    Returns
    -------
    OrderedInterconnectedSystem
        The same wiring, with a block per signal fault (named
        ``fault_<faulty signal>``) whose output, the faulty signal, is a
        new output of the loop; a :class:`Noise` adds its external input
        ``n_<signal>`` (defaulting to 0 in :func:`iictrl.simulate`; give
        it :func:`fault_inputs` for the noise). The loop's initial state
        (:func:`~iictrl.wiring.initial_state`) starts every fault block at
        rest (a :class:`Delay` on its `initial`, a held value at 0).
        Nothing else of the loop changes: before its onset a windowed
        fault gives the healthy loop's signals bit for bit.

    Raises
    ------
    ValueError
        A target that is no signal or block input of the loop (near
        matches named), a :class:`RateLimit` target that is no command
        filter, a faulty signal name already in the loop.
    """
    from .filters import filter_channels
    from .wiring import rebuild
    if getattr(loop, "wiring", None) is None:
        raise ValueError(f"loop: '{getattr(loop, 'name', loop)}' was not "
                         f"made by iictrl.closed_loop")
    for f in faults:
        if not isinstance(f, Fault):
            raise TypeError(f"faults must be iictrl faults (Stuck, "
                            f"LossOfEffectiveness, Delay, Noise, "
                            f"RateLimit), got {f!r}")
    final = name or f"{loop.name}_faulty"
    out = rebuild(loop, list(loop.syslist), name=final) if not faults \
        else loop
    for f in faults:
        blocks = list(out.syslist)
        if isinstance(f, RateLimit):
            channels = filter_channels(out)
            filters = {c["filter"] for c in channels}
            owner = {c["output"]: c["filter"] for c in channels}
            fname = f.target if f.target in filters else owner.get(f.target)
            if fname is None:
                raise ValueError(f"RateLimit target {f.target!r} is neither "
                                 f"a command filter nor one's output "
                                 f"(filters {sorted(filters)})")
            blocks = [f.replace(b) if b.name == fname else b
                      for b in blocks]
            out = rebuild(out, blocks, name=final)
            continue
        signal, readers = _readers(out, f.target)
        faulty = f"{signal}_{f.suffix}"
        existing = {s for b in blocks for s in b.output_labels}
        if faulty in existing or f"fault_{faulty}" in {b.name
                                                      for b in blocks}:
            raise ValueError(f"the faulty signal {faulty!r} is already in "
                             f"the loop (one {type(f).__name__} per signal)")
        blk = f.block(signal, faulty, f"fault_{faulty}")
        extra = [f.input_name] if isinstance(f, Noise) else []
        out = rebuild(out, blocks + [blk], aliases={r: faulty
                                                    for r in readers},
                      inputs=extra, name=final,
                      defaults={n: 0.0 for n in extra})
    return out


def fault_inputs(faults: Sequence[Fault], T: ArrayLike,
                 rng: np.random.Generator) -> dict:
    """The external inputs the faults add, sampled on `T`.

    Parameters
    ----------
    faults : sequence of Fault
        Faults already injected (:func:`inject_faults`).
    T : array_like
        Time points [s].
    rng : numpy.random.Generator

    Returns
    -------
    dict
        ``{input name: samples}`` (the noise of every :class:`Noise`).
    """
    out = {}
    for f in faults:
        for k, fn in f.inputs().items():
            out[k] = fn(T, rng)
    return out
