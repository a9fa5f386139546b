"""Constrained command filter and linear reference prefilter blocks.

The command filter is the magnitude- and rate-limited second-order filter
of Farrell et al. (IEEE TAC 2009), Fig. 1 of the paper::

    q1' = q2
    q2' = 2 ζ ω_n [ S_R( ω_n/(2ζ) · (S_M(x_cd) − q1) ) − q2 ]

with outputs x_c = q1 and ẋ_c = q2; S_M clips to [lower, upper] and S_R to
[−rate, rate]. In its linear region it is ω_n²/(s² + 2ζω_n s + ω_n²).
"""

from __future__ import annotations

from collections.abc import Sequence

import control as ct

import numpy as np
from numpy.typing import ArrayLike

from . import _validate as v
from .backends.elementwise import Record, clip, rows
from .backends.ordered import Block, BlockKernel
from .errors import NonFiniteSignalError

__all__ = ["command_filter", "reference_prefilter", "filter_output_names",
           "active_limits", "filter_channels"]


def filter_output_names(input_name: str) -> tuple[str, str]:
    """Default output names ``(x_c, x_c_dot)`` for a desired command name.

    ``'x2_cd'`` gives ``('x2_c', 'x2_c_dot')``; a name not ending in ``_cd``
    gets ``_c`` and ``_c_dot`` appended.
    """
    base = input_name[:-3] if input_name.endswith("_cd") else input_name
    return f"{base}_c", f"{base}_c_dot"


class _FarrellDynamics:
    """Picklable update function of the constrained command filter."""

    def __init__(self, name, inputs, omega_n, zeta, lower, upper, rate):
        self.name = name
        self.inputs = inputs
        self.omega_n = omega_n
        self.zeta = zeta
        self.lower = lower
        self.upper = upper
        self.rate = rate
        self.gain = omega_n / (2.0 * zeta)     # rate command per unit error
        self.pole = 2.0 * zeta * omega_n       # rate-loop bandwidth [rad/s]
        n = len(inputs)
        self.record = Record("farrell", **{
            k: np.broadcast_to(np.asarray(val, float), (n,)).copy()
            for k, val in (("lower", lower), ("upper", upper),
                           ("rate", rate), ("gain", self.gain),
                           ("pole", self.pole))})

    def __call__(self, t, x, u, params):
        if not np.isfinite(u).all():
            # the channel (row) of the first non-finite entry; a batch has
            # the cases along a second axis
            bad = self.inputs[int(np.argwhere(~np.isfinite(
                np.reshape(u, (len(self.inputs), -1))))[0][0])]
            raise NonFiniteSignalError(
                f"command filter '{self.name}': input '{bad}' is not finite "
                f"at t = {t:.6g} s", t=t, block=self.name, signal=bad)
        return farrell_update(t, x, u, self.record.value)

    def kernel(self, params=None):
        """Numba kernel (:mod:`iictrl.backends.fused`): :func:`farrell_update`,
        compiled; the outputs are the states."""
        return BlockKernel(farrell_update, None, self.record.packed,
                           self.record.fields)


def active_limits(sys, x, u, t=0.0):
    """The command-filter limits active at an operating point.

    A limit is active when the filter's input lies strictly outside its
    magnitude range, or its rate command strictly beyond the rate limit:
    there the saturation's slope is zero, so a linearization sees no path
    through that channel.

    Parameters
    ----------
    sys : InterconnectedSystem
        A loop holding :func:`command_filter` blocks (iictrl's ordered
        interconnection, as :func:`~iictrl.wiring.closed_loop` makes).
    x, u : array_like
        States and inputs of `sys` at the point.
    t : float, optional
        Time [s] (default 0).

    Returns
    -------
    list of dict
        One per active limit: ``filter`` (block name), ``channel``
        (input signal), ``limit`` ('magnitude' or 'rate'), ``value``
        (the input [unit] or the rate command [unit/s]) and ``bound``
        (the limit it exceeds).
    """
    x, u = np.asarray(x, float), np.asarray(u, float)
    ulist, _ = sys._compute_static_io(t, x, u)
    found = []
    offsets = {blk.name: (io, so) for blk, io, so in zip(
        sys.syslist, sys.input_offset, sys.state_offset)}
    for ch in filter_channels(sys):
        io, so = offsets[ch["filter"]]
        c = ch["index"]
        x_cd = float(ulist[io + c])
        lo, hi = ch["lower"], ch["upper"]
        if x_cd < lo or x_cd > hi:
            found.append(dict(filter=ch["filter"], channel=ch["input"],
                              limit="magnitude", value=x_cd,
                              bound=lo if x_cd < lo else hi))
            continue
        cmd = ch["gain"] * (x_cd - float(x[so + 2 * c]))
        if abs(cmd) > ch["rate"]:
            found.append(dict(filter=ch["filter"], channel=ch["input"],
                              limit="rate", value=cmd, bound=ch["rate"]))
    return found


def filter_channels(sys):
    """The channels of every :func:`command_filter` block of `sys`.

    Parameters
    ----------
    sys : InterconnectedSystem
        A loop (or any interconnection of python-control systems).

    Returns
    -------
    list of dict
        Per channel, in block order: ``filter`` (block name), ``index``
        (channel of the block), ``input`` (its x_cd signal) and
        ``output`` (its x_c signal), ``lower``, ``upper`` [unit],
        ``rate`` [unit/s] and ``gain`` = ω_n/(2ζ) [1/s] (the rate
        command is gain·(S_M(x_cd) − x_c)).
    """
    out = []
    for blk in getattr(sys, "syslist", ()):
        dyn = getattr(blk, "updfcn", None)
        if not isinstance(dyn, _FarrellDynamics):
            continue
        p = dyn.record.value
        for c, name in enumerate(dyn.inputs):
            out.append(dict(filter=blk.name, index=c, input=name,
                            output=blk.output_labels[2 * c],
                            lower=float(p.lower[c]), upper=float(p.upper[c]),
                            rate=float(p.rate[c]), gain=float(p.gain[c])))
    return out


def farrell_update(t, x, u, p, out=None):
    """The constrained command filter, the one definition (every backend).

    Per channel c: q1' = q2, q2' = 2ζω_n [S_R(ω_n/(2ζ) (S_M(x_cd) − q1)) −
    q2] with S_M, S_R the magnitude and rate saturations; x = [q1, q2 per
    channel] [unit, unit/s], u = x_cd per channel, p: ``lower``,
    ``upper`` [unit], ``rate`` [unit/s], ``gain`` = ω_n/(2ζ) [1/s],
    ``pole`` = 2ζω_n [rad/s], one entry per channel. Elementwise over
    cases (:mod:`iictrl.backends.elementwise`).
    """
    nch = u.shape[0]
    dx = rows(x, 2 * nch, out)
    for c in range(nch):
        x_cd = clip(u[c], p.lower[c], p.upper[c])                     # S_M
        rate_cmd = clip(p.gain[c] * (x_cd - x[2 * c]), -p.rate[c],
                        p.rate[c])                                    # S_R
        dx[2 * c] = x[2 * c + 1]
        dx[2 * c + 1] = p.pole[c] * (rate_cmd - x[2 * c + 1])
    return dx


def _states_output(t, x, u, params):
    return x


def command_filter(inputs: str | Sequence[str], omega_n: ArrayLike,
                   zeta: ArrayLike = 1.0, lower: ArrayLike = -np.inf,
                   upper: ArrayLike = np.inf, rate: ArrayLike = np.inf,
                   outputs: Sequence[str] | None = None,
                   name: str | None = None) -> ct.NonlinearIOSystem:
    """Create a magnitude- and rate-constrained command filter block.

    Parameters
    ----------
    inputs : str or list of str
        Names of the desired commands x_cd, one per channel (for example
        ``'x2_cd'``). The unit of each channel is the unit of its command.
    omega_n : float or array_like
        Natural frequency ω_n per channel [rad/s], > 0.
    zeta : float or array_like, optional
        Damping ratio ζ per channel [-], > 0 (default 1). With ζ >= 1 and an
        initial state at rest inside the limits, the output never leaves
        [lower, upper]; with ζ < 1 it can overshoot them.
    lower, upper : float or array_like, optional
        Magnitude limits per channel [unit of the command]; either may be
        infinite (default −inf, +inf); lower < upper.
    rate : float or array_like, optional
        Rate limit ``|ẋ_c|`` <= rate per channel [unit/s], > 0, may be inf
        (default).
    outputs : list of str, optional
        Output names, two per channel in the order
        ``[x_c, x_c_dot, ...]``. Default from :func:`filter_output_names`.
    name : str, optional
        System name (default: the first input without ``_cd``, plus
        ``'_filter'``, for example ``'x2_filter'``).

    Returns
    -------
    NonlinearIOSystem
        The filter block.

    Notes
    -----
    ======== =========================================================
    Inputs   ``x_cd`` per channel: desired command [unit]
    Outputs  ``x_c`` filtered command [unit], ``x_c_dot`` its rate
             [unit/s], per channel (no direct feedthrough)
    States   the same names as the outputs (q1 = x_c, q2 = ẋ_c)
    Params   none (the design constants are fixed at construction)
    ======== =========================================================

    The state q2 tracks the clipped rate command through a first-order lag,
    so ``|ẋ_c|`` <= rate holds whenever it holds initially.

    Examples
    --------
    >>> import iictrl
    >>> filt = iictrl.command_filter('x2_cd', omega_n=40, zeta=1,
    ...                              lower=-0.8, upper=0.8, rate=5)
    >>> filt.output_labels
    ['x2_c', 'x2_c_dot']
    """
    inputs = v.signal_names(inputs, "inputs")
    nch = len(inputs)
    omega_n = v.positive(omega_n, "omega_n", shape=(nch,))
    zeta = v.positive(zeta, "zeta", shape=(nch,))
    lower = v.as_real_array(lower, "lower", shape=(nch,), allow_inf=True)
    upper = v.as_real_array(upper, "upper", shape=(nch,), allow_inf=True)
    if (lower >= upper).any():
        raise ValueError(f"lower must be < upper for every channel, got "
                         f"lower={lower.tolist()}, upper={upper.tolist()}")
    if (lower == np.inf).any() or (upper == -np.inf).any():
        raise ValueError("lower must be < inf and upper > -inf")
    rate = v.positive(rate, "rate", shape=(nch,), allow_inf=True)
    if outputs is None:
        outputs = [s for name_ in inputs for s in filter_output_names(name_)]
    outputs = v.signal_names(outputs, "outputs", count=2 * nch)
    if name is None:
        first = inputs[0]
        name = (first[:-3] if first.endswith("_cd") else first) + "_filter"
    dynamics = _FarrellDynamics(name, inputs, omega_n, zeta, lower, upper,
                                rate)
    return Block(dynamics, _states_output, inputs=list(inputs),
                 outputs=list(outputs), states=list(outputs), name=name,
                 feedthrough=False, batch=True, kernel=dynamics.kernel)


def reference_prefilter(omega_n: float, zeta: float = 1.0, input: str = "r",
                        outputs: Sequence[str] | None = None,
                        acceleration: bool = False,
                        name: str = "prefilter") -> ct.StateSpace:
    """Create a linear second-order reference prefilter block.

    ẍ_d = ω_n² (r − x_d) − 2 ζ ω_n ẋ_d, that is
    x_d/r = ω_n²/(s² + 2ζω_n s + ω_n²).

    Parameters
    ----------
    omega_n : float
        Natural frequency [rad/s], > 0.
    zeta : float, optional
        Damping ratio [-], > 0 (default 1: no overshoot to a step).
    input : str, optional
        Name of the raw reference r (default ``'r'``) [unit of x_d].
    outputs : list of str, optional
        Names of x_d, ẋ_d (and ẍ_d when `acceleration`); default
        ``['x_d', 'x_d_dot'(, 'x_d_ddot')]``.
    acceleration : bool, optional
        Also output ẍ_d (a direct feedthrough from r). Default False.
    name : str, optional
        System name (default ``'prefilter'``).

    Returns
    -------
    StateSpace
        Named linear system.

    Notes
    -----
    ======== ===================================================
    Inputs   ``r`` raw reference [unit]
    Outputs  ``x_d`` [unit], ``x_d_dot`` [unit/s],
             optional ``x_d_ddot`` [unit/s²]
    States   ``x_d``, ``x_d_dot``
    Params   none
    ======== ===================================================

    Examples
    --------
    >>> import iictrl
    >>> pre = iictrl.reference_prefilter(omega_n=2.0, zeta=1.0)
    >>> pre.output_labels
    ['x_d', 'x_d_dot']
    """
    omega_n = float(v.positive(omega_n, "omega_n"))
    zeta = float(v.positive(zeta, "zeta"))
    if not isinstance(input, str) or not input:
        raise TypeError(f"input must be a non-empty string, got {input!r}")
    nout = 3 if acceleration else 2
    if outputs is None:
        outputs = ["x_d", "x_d_dot", "x_d_ddot"][:nout]
    outputs = v.signal_names(outputs, "outputs", count=nout)
    w2 = omega_n ** 2
    A = np.array([[0.0, 1.0], [-w2, -2.0 * zeta * omega_n]])
    B = np.array([[0.0], [w2]])
    C = np.vstack([np.eye(2), A[1:]])[:nout]
    D = np.vstack([np.zeros((2, 1)), B[1:]])[:nout]
    return ct.ss(A, B, C, D, inputs=[input], outputs=list(outputs),
                 states=list(outputs[:2]), name=name)
