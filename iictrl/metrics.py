"""Metrics of responses (toolbox; the studies' own metrics build on it).

:func:`transient_metrics` gives the transient of a step response
(overshoot, rise and settling times, peak) beside its peak tracking error,
with the definitions of :func:`control.step_info`. The campaign metrics
(:class:`Tracking`, :class:`Peak`, :class:`TimeAtLimits` and a function of
your own as :class:`Metric`) give named numbers of one run for
:class:`~iictrl.montecarlo.Campaign`.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["transient_metrics", "Tracking", "Peak", "TimeAtLimits",
           "Metric"]


def transient_metrics(t: ArrayLike, y: ArrayLike, y_ref: ArrayLike,
                      final: float, start: float = 0.0,
                      threshold: float = 0.02) -> dict:
    """Transient of a step response beside its tracking error.

    The definitions are those of :func:`control.step_info`, on the
    normalized response s = (y − start)/(final − start); a quantity the
    run does not reach (a short run) is NaN instead of an error.

    Parameters
    ----------
    t : array_like
        Time [s].
    y, y_ref : array_like
        The response and the reference it tracks (same unit).
    final : float
        Value the step goes to (same unit), not equal to `start`.
    start : float, optional
        Value the step starts from (default 0).
    threshold : float, optional
        Settling band, a fraction of the step (default 0.02).

    Returns
    -------
    dict
        ``overshoot_percent`` and ``undershoot_percent`` [%] of the step,
        ``peak`` [unit] (largest ``|y − start|``) and ``peak_time`` [s],
        ``rise_time`` (10 % to 90 % of the step) and ``settling_time``
        (from which on ``|s − 1|`` < `threshold`; NaN if not settled at the
        end) [s], and ``peak_error`` = max ``|y − y_ref|`` [unit] with
        ``peak_error_time`` [s] over the whole run.

    Raises
    ------
    ValueError
        If `t` is not increasing, `y` or `y_ref` is not shaped like it,
        `final` equals `start`, or `threshold` is outside (0, 1).
    """
    t = np.asarray(t, float)
    y = np.asarray(y, float)
    y_ref = np.asarray(y_ref, float)
    if t.ndim != 1 or t.size < 2 or not (np.diff(t) > 0).all():
        raise ValueError("t must be a 1-D array of at least 2 strictly "
                         "increasing times [s]")
    for name, a in (("y", y), ("y_ref", y_ref)):
        if a.shape != t.shape:
            raise ValueError(f"{name} must have the shape of t {t.shape}, "
                             f"got {a.shape}")
    if not (np.isfinite(final) and np.isfinite(start)):
        raise ValueError(f"final and start must be finite, got "
                         f"{final!r} and {start!r}")
    if final == start:
        raise ValueError(f"final must differ from start, got {final!r}")
    if not 0.0 < threshold < 1.0:
        raise ValueError(f"threshold must be in (0, 1) (a fraction of the "
                         f"step), got {threshold!r}")
    s = (y - start) / (final - start)
    k = int(np.argmax(np.abs(y - start)))

    def first(cond):
        idx = np.flatnonzero(cond)
        return t[idx[0]] if idx.size else np.nan

    outside = np.flatnonzero(np.abs(s - 1.0) >= threshold)
    if outside.size == 0:
        settling = t[0]
    elif outside[-1] + 1 < t.size:
        settling = t[outside[-1] + 1]
    else:
        settling = np.nan
    err = np.abs(y - y_ref)
    j = int(np.argmax(err))
    return {"overshoot_percent": float(max(0.0, s.max() - 1.0) * 100),
            "undershoot_percent": float(max(0.0, -s.min()) * 100),
            "peak": float(y[k]), "peak_time": float(t[k]),
            "rise_time": float(first(s >= 0.9) - first(s >= 0.1)),
            "settling_time": float(settling),
            "peak_error": float(err[j]), "peak_error_time": float(t[j])}


# -- campaign metrics: named numbers of one run ------------------------------
#
# A campaign metric declares the metric names it gives (``names``) and the
# signals it reads (``signals``, recorded by the campaign's batches; None:
# every output), is bound to the campaign's loop and horizon before the
# first case (``bind``, which checks its signals exist), and maps one
# run (a `control.TimeResponseData` with named outputs) to
# ``{name: float}``.

def _signal(resp, name):
    return np.asarray(resp.outputs[name], float)


def _check_signals(loop, signals, what):
    missing = [s for s in signals if s not in loop.output_labels]
    if missing:
        raise ValueError(f"{what}: {missing} are not outputs of the loop "
                         f"(outputs: {loop.output_labels})")


class Tracking:
    """Tracking error of an output against its reference.

    Parameters
    ----------
    output, reference : str
        Loop outputs (same unit).
    window : float, optional
        The final window [s] of the ``_max_last`` metric (default: the
        last fifth of the horizon).
    tol : float, optional
        With it, ``<output>_tracks`` is 1.0 when the final window's
        max ``|error|`` <= `tol` [unit], else 0.0.
    lost : float, optional
        With it, a campaign's case whose final-window max ``|error|`` exceeds
        `lost` [unit] has the status ``diverged`` ("lost track"), as one a
        guard stopped.

    Notes
    -----
    Metrics, in the output's unit: ``<output>_err_rms`` (whole run),
    ``<output>_err_max_last`` (max ``|error|`` over the final window),
    and ``<output>_tracks`` with `tol`.
    """

    def __init__(self, output, reference, window=None, tol=None,
                 lost=None):
        from ._validate import real_scalar
        for what, v in (("output", output), ("reference", reference)):
            if not isinstance(v, str) or not v:
                raise ValueError(f"{what} must be a signal name, got {v!r}")
        self.output, self.reference = output, reference
        self.window = None if window is None else real_scalar(
            window, "window [s]", low=0, low_open=True)
        self.tol = None if tol is None else real_scalar(
            tol, "tol", low=0)
        self.lost = None if lost is None else real_scalar(
            lost, "lost", low=0, low_open=True)
        self.signals = (output, reference)
        self.names = (f"{output}_err_rms", f"{output}_err_max_last") + (
            (f"{output}_tracks",) if tol is not None else ())

    def bind(self, loop, horizon):
        """Check the signals; the window defaults to horizon/5 [s]."""
        _check_signals(loop, self.signals, f"Tracking({self.output!r}, "
                                           f"{self.reference!r})")
        if self.window is None:
            self.window = horizon / 5.0
        elif self.window > horizon:
            raise ValueError(f"window must be <= the horizon ({horizon:g} "
                             f"s), got {self.window!r}")
        return self

    def describe(self):
        out = ["tracking", self.output, self.reference, self.window,
               self.tol]
        return out + [self.lost] if self.lost is not None else out

    def verdict(self, values):
        """Why a run with these metric values lost track (None: it did
        not, or no `lost` bound)."""
        last = values[self.names[1]]
        if self.lost is not None and not last <= self.lost:
            return (f"lost track: final-window max |{self.output} - "
                    f"{self.reference}| {last:.3g} > {self.lost:g}")
        return None

    def __call__(self, resp):
        t = np.asarray(resp.time, float)
        e = _signal(resp, self.output) - _signal(resp, self.reference)
        tail = t >= t[-1] - self.window
        last = float(np.max(np.abs(e[tail])))
        out = {self.names[0]: float(np.sqrt(np.mean(e ** 2))),
               self.names[1]: last}
        if self.tol is not None:
            out[self.names[2]] = float(last <= self.tol)
        return out


class Peak:
    """Extremes of a signal over the run.

    Parameters
    ----------
    signal : str
        A loop output.

    Notes
    -----
    Metrics, in the signal's unit: ``<signal>_max``, ``<signal>_min``
    and ``<signal>_abs_max``.
    """

    def __init__(self, signal):
        if not isinstance(signal, str) or not signal:
            raise ValueError(f"signal must be a signal name, got {signal!r}")
        self.signal = signal
        self.signals = (signal,)
        self.names = (f"{signal}_max", f"{signal}_min", f"{signal}_abs_max")

    def bind(self, loop, horizon):
        _check_signals(loop, self.signals, f"Peak({self.signal!r})")
        return self

    def describe(self):
        return ["peak", self.signal]

    def __call__(self, resp):
        y = _signal(resp, self.signal)
        return dict(zip(self.names, (float(np.max(y)), float(np.min(y)),
                                     float(np.max(np.abs(y))))))


class TimeAtLimits:
    """Time each command filter spends at its magnitude and rate limits.

    A channel is at its magnitude limit while its input x_cd lies
    outside [lower, upper], and at its rate limit while the rate command
    ω_n/(2ζ)·(x_cd − x_c) exceeds the rate limit (as
    :func:`~iictrl.filters.active_limits` decides at one point), sample
    by sample on the output grid: each sample counts for the interval
    to the next one.

    Parameters
    ----------
    filters : sequence of str, optional
        Names of the :func:`~iictrl.filters.command_filter` blocks
        (default every one of the loop).

    Notes
    -----
    Metrics [s], per channel with output x_c: ``<x_c>_at_magnitude_s``
    and ``<x_c>_at_rate_s``.
    """

    def __init__(self, filters=None):
        if isinstance(filters, str):
            filters = (filters,)
        self.filters = None if filters is None else tuple(filters)
        self.channels = None
        self.signals = self.names = None

    def bind(self, loop, horizon):
        from .filters import filter_channels
        chans = filter_channels(loop)
        have = sorted({c["filter"] for c in chans})
        if self.filters is not None:
            unknown = [f for f in self.filters if f not in have]
            if unknown:
                raise ValueError(f"TimeAtLimits: {unknown} are not command "
                                 f"filters of the loop (its filters: "
                                 f"{have})")
            chans = [c for c in chans if c["filter"] in self.filters]
        self.channels = chans
        self.signals = tuple(s for c in chans
                             for s in (c["input"], c["output"]))
        _check_signals(loop, self.signals, "TimeAtLimits")
        self.names = tuple(f"{c['output']}_at_{kind}_s" for c in chans
                           for kind in ("magnitude", "rate"))
        return self

    def describe(self):
        return ["time-at-limits", list(self.filters or [])]

    def __call__(self, resp):
        t = np.asarray(resp.time, float)
        # each sample holds for the interval to the next (ZOH); the last
        # sample ends the run
        span = np.append(np.diff(t), 0.0)
        out = {}
        for c in self.channels:
            x_cd = _signal(resp, c["input"])
            x_c = _signal(resp, c["output"])
            mag = (x_cd < c["lower"]) | (x_cd > c["upper"])
            rate = ~mag & (np.abs(c["gain"] * (x_cd - x_c)) > c["rate"])
            out[f"{c['output']}_at_magnitude_s"] = float(np.sum(span[mag]))
            out[f"{c['output']}_at_rate_s"] = float(np.sum(span[rate]))
        return out


class Metric:
    """A metric of your own: a function of one run.

    Parameters
    ----------
    function : callable
        ``function(resp)`` with `resp` a `control.TimeResponseData`
        (``resp.outputs['name']``), returning a float (one name) or a
        mapping ``{name: float}`` holding every name of `names`. A
        module-level function: campaigns send it to their workers.
    names : sequence of str, optional
        The metric names it gives (default its ``__name__``).
    signals : sequence of str, optional
        The outputs it reads (default every output of the loop).
    """

    def __init__(self, function, names=None, signals=None):
        if not callable(function):
            raise TypeError(f"function must be callable, got {function!r}")
        self.function = function
        if names is None:
            names = (getattr(function, "__name__", None),)
        if isinstance(names, str):
            names = (names,)
        names = tuple(names)
        if not names or not all(isinstance(n, str) and n and n != "<lambda>"
                                for n in names):
            raise ValueError(f"names must be non-empty metric names, got "
                             f"{names!r} (a lambda needs names=)")
        self.names = names
        self.signals = None if signals is None else tuple(signals)

    def bind(self, loop, horizon):
        if self.signals is not None:
            _check_signals(loop, self.signals, f"Metric({self.names})")
        return self

    def describe(self):
        f = self.function
        return ["function", f"{getattr(f, '__module__', '?')}."
                            f"{getattr(f, '__qualname__', repr(f))}",
                list(self.names)]

    def __call__(self, resp):
        value = self.function(resp)
        if isinstance(value, Mapping):
            missing = [n for n in self.names if n not in value]
            if missing:
                raise ValueError(f"metric {self.describe()[1]} did not "
                                 f"return {missing}")
            return {n: float(value[n]) for n in self.names}
        if len(self.names) != 1:
            raise ValueError(f"metric {self.describe()[1]} returned one "
                             f"number for the names {self.names}")
        return {self.names[0]: float(value)}


def campaign_metric(spec):
    """`spec` as a campaign metric: one of the classes above, or a plain
    function (:class:`Metric` with its name)."""
    if all(hasattr(spec, a) for a in ("bind", "names", "signals")):
        return spec
    if callable(spec):
        return Metric(spec)
    raise TypeError(f"metrics: {spec!r} is neither a metric (Tracking, "
                    f"Peak, TimeAtLimits, Metric) nor a function")
