"""Metrics of responses (toolbox; the studies' own metrics build on it).

:func:`transient_metrics` gives the transient of a step response
(overshoot, rise and settling times, peak) beside its peak tracking error,
with the definitions of :func:`control.step_info`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["transient_metrics"]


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
