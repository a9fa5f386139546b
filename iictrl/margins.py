"""Frozen-parameter loop analysis: freezing, broken loops, margins.

An adaptive loop has no classical margins. The practitioner's substitute:
fix the adaptation at an operating point, linearize, and read gain, phase,
disk and delay margins at the actuator inputs. Two freezings:

* ``'integrators'``: dθ̂/dt := 0 while β = rΦx̄ stays in the loop. The
  estimate θ̂ + β still reacts, instantly, to x̄: this is the I&I
  controller's proportional action, and part of the loop's dynamics.
* ``'estimates'``: θ̂ + β held at its operating-point value: the
  certainty-equivalence controller with fixed parameters.

A third linearization, ``'none'``, freezes nothing: the adaptive loop
itself, θ̂ dynamics included, linearized at an equilibrium. With σ > 0 the
equilibrium is isolated (σ pulls θ̂ + β towards θ0) and this is the local
margin of the adaptive loop; with σ = 0 the equilibria form a continuum
and the linearization has zero eigenvalues along it. It is the only one of
the three on which σ acts directly.

Loops are broken by name (:func:`~iictrl.wiring.closed_loop`, ``cut=``)
and linearized with `control.linearize`; :func:`loop_margins` reads the
margins; :func:`margins_table` flattens them into rows (one per loop
break, ready for ``pandas.DataFrame``) and :func:`jsonable` makes them
valid JSON.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import copy
import math

import numpy as np
from numpy.typing import ArrayLike
import control as ct

from .backstepping import controller_law, find_law
from .errors import SimulationError

__all__ = ["freeze_at", "frozen_loop", "loop_transfer", "loop_margins",
           "disk_margin", "balanced_sensitivity", "crossovers",
           "margins_table", "jsonable", "state_at", "cut_loop_transfers",
           "refine_equilibrium", "sweep_configurations", "sweep_rows",
           "FREEZINGS", "MarginsTable", "margins_along", "ALONG_WORST",
           "LINEARIZATIONS"]

#: The two freezings of the adaptation (see the module docstring).
FREEZINGS = ("integrators", "estimates")
#: Every linearization :func:`frozen_loop` knows: the two freezings and
#: ``'none'``, the live adaptive loop.
LINEARIZATIONS = FREEZINGS + ("none",)


def freeze_at(block, mode, x_block, u_block):
    """Frozen copy of a controller block at the point (x_block, u_block).

    Parameters
    ----------
    block : NonlinearIOSystem
        From :func:`~iictrl.backstepping.ii_controller`.
    mode : {'integrators', 'estimates'}
    x_block, u_block : array_like
        Controller state and inputs at the operating point.

    Returns
    -------
    NonlinearIOSystem
    """
    if mode not in FREEZINGS:
        raise ValueError(f"mode must be one of {FREEZINGS}, got {mode!r}")
    law = controller_law(block)
    frozen = copy.copy(law)
    frozen.__dict__.pop("_batch_cache", None)
    frozen.freeze = mode
    steps = law.evaluate(0.0, np.asarray(x_block, float),
                         np.asarray(u_block, float))
    frozen.frozen_estimates = [np.array(q["theta_est"]) for q in steps]
    sys = ct.nlsys(frozen.update, frozen.output, inputs=block.input_labels,
                   outputs=block.output_labels, states=block.state_labels,
                   name=block.name)
    return sys


def loop_transfer(sys_open: ct.InterconnectedSystem, x_op: ArrayLike,
                  u_op: ArrayLike, inject: Sequence[str],
                  returned: Sequence[str],
                  allow_saturated: bool = False) -> ct.StateSpace:
    """Loop transfer function of a broken loop, as a named StateSpace.

    With the loop broken at an actuator input, the injected signal ``u``
    and the signal that would have driven it ``y``: the loop closes with
    u = y, so L(s) = −G_yu(s) in python-control's negative-feedback
    convention (closed loop L/(1 + L)).

    Parameters
    ----------
    sys_open : InterconnectedSystem
        The loop with the actuator input(s) cut (see
        :func:`~iictrl.wiring.closed_loop`, ``cut=``).
    x_op, u_op : array_like
        Operating point (states, inputs of `sys_open`).
    inject : list of str
        Names of the injected inputs.
    returned : list of str
        Names of the returned outputs, in the same order.
    allow_saturated : bool, optional
        Linearize even where a command filter's magnitude or rate limit
        is active (:func:`~iictrl.filters.active_limits`): its channel then
        has zero slope, and the margins describe a loop that is open
        there. Default False: that is an error.

    Returns
    -------
    StateSpace
        L(s), inputs `inject`, outputs `returned`.

    Raises
    ------
    ValueError
        A command filter's limit is active at the operating point (naming
        the filter, channel and limit; unless `allow_saturated`), or L(s)
        is identically zero (no path from `inject` back to `returned`).
    """
    if not allow_saturated and hasattr(sys_open, "_compute_static_io"):
        from .filters import active_limits
        active = active_limits(sys_open, x_op, u_op)
        if active:
            raise ValueError(
                "the operating point saturates " + "; ".join(
                    f"command filter '{a['filter']}' ({a['channel']}: "
                    f"{a['limit']} limit {a['bound']:.6g}, at "
                    f"{a['value']:.6g})" for a in active)
                + ": the loop is open there and its margins would be "
                  "meaningless (pass allow_saturated=True to linearize "
                  "anyway)")
    lin = ct.linearize(sys_open, x_op, u_op, copy_names=True)
    i_in = [lin.input_labels.index(n) for n in inject]
    i_out = [lin.output_labels.index(n) for n in returned]
    G = ct.ss(lin.A, lin.B[:, i_in], -lin.C[i_out, :], -lin.D[np.ix_(
        i_out, i_in)], inputs=list(inject), outputs=list(returned),
        states=lin.state_labels, name="L")
    _refuse_zero_loop(G)
    return G


def _refuse_zero_loop(L):
    """ValueError when L(s) is identically zero (its frequency response
    vanishes on a wide grid): a broken loop has no margins, and reporting
    infinite ones would mislead."""
    w = np.logspace(-4, 4, 81)
    resp = ct.frequency_response(L, w)
    mag = np.abs(np.asarray(resp.complex))
    if not np.any(mag > 0):
        raise ValueError(
            f"L(s) from {list(L.input_labels)} to {list(L.output_labels)} "
            f"is identically zero: nothing of the injected signal returns "
            f"(a saturated element or a path cut elsewhere); the loop has "
            f"no margins")


def loop_margins(L: ct.StateSpace, omega: ArrayLike | None = None,
                 crossover_omega: ArrayLike | None = None) -> dict:
    """Gain, phase, disk and delay margins of a loop transfer function.

    Parameters
    ----------
    L : StateSpace
        SISO (loop-at-a-time) or MIMO loop transfer function.
    omega : array_like, optional
        Frequency grid [rad/s] for the disk margins (default 1e-3..1e3).
    crossover_omega : array_like, optional
        Grid [rad/s] on which crossovers are bracketed before refinement
        (default :func:`crossovers`').

    Returns
    -------
    dict
        ``open_loop_unstable_poles`` (count),
        ``closed_loop_max_real_pole`` [1/s] and ``closed_loop_stable``
        (bool: that pole is below 1e-9 1/s; a frozen loop keeps poles at
        the origin, e.g. the frozen integrators of the adaptation, whose
        margins then describe the loop around those marginal modes; with
        a pole to the right the margins describe an unstable loop and the
        delay margin is 0). SISO: ``gain_margin`` [-] (and
        ``gain_margin_dB``), the one nearest to 1 of
        ``gain_margin_lower`` (largest destabilizing gain factor below 1;
        0 if none) and ``gain_margin_upper`` (smallest above 1; inf if
        none), ``phase_margin``
        [deg], ``gain_crossover`` [rad/s] (the crossover of that phase
        margin; NaN if none) and ``phase_crossover`` [rad/s] (of that
        gain margin; NaN if none), ``gain_crossovers`` and
        ``phase_crossovers`` (lists of every crossover [rad/s]),
        ``delay_margin`` [s] = min over gain crossovers ω_k of
        (PM_k mod 360°)/ω_k (0 if the closed loop is unstable; a crossover
        with PM_k < 0 of a stable, conditionally stable loop counts with
        PM_k + 360°) and ``delay_margin_frequency`` [rad/s], the crossover
        that sets it,
        ``disk_margin`` α (balanced, :func:`disk_margin`),
        ``disk_gain_margin`` [-] (and in dB), ``disk_phase_margin``
        [deg]. MIMO: the disk margins only, for independent simultaneous
        perturbations of every channel (:func:`disk_margin`,
        ``structure='diagonal'``, python-control's definition), and
        ``disk_margin_full`` [-], the smaller margin against a full
        complex perturbation that also couples the channels (it depends
        on the channels' units).
    """
    _refuse_zero_loop(L)
    omega = np.logspace(-3, 3, 2000) if omega is None else np.asarray(omega)
    out = {}
    # margins only mean something for a loop that is stable when closed;
    # with open-loop unstable poles (the AHV short period) the Nyquist
    # count, not the crossing values alone, decides
    p_open = np.linalg.eigvals(np.asarray(L.A)) if L.nstates else []
    cl = ct.feedback(L, np.eye(L.ninputs) if L.ninputs > 1 else 1)
    p_cl = cl.poles()
    out["open_loop_unstable_poles"] = int(np.sum(np.real(p_open) > 1e-9))
    out["closed_loop_max_real_pole"] = float(np.max(np.real(p_cl))) \
        if len(p_cl) else -np.inf
    stable = out["closed_loop_max_real_pole"] < 1e-9
    out["closed_loop_stable"] = bool(stable)
    if L.ninputs == 1 and L.noutputs == 1:
        wgc, pm, wpc, gm = crossovers(L, crossover_omega)
        # a conditionally stable loop (the AHV short period) has gain
        # margins on both sides of 1: a gain reduction (GM < 1) and a gain
        # increase (GM > 1) that destabilize; the binding one is the
        # nearest to 1 on a log scale
        low, high = gm[(gm > 0) & (gm < 1)], gm[gm >= 1]
        out["gain_margin_lower"] = float(np.max(low)) if low.size else 0.0
        out["gain_margin_upper"] = float(np.min(high)) if high.size \
            else np.inf
        near = gm[gm > 0]
        gbind = float(near[np.argmin(np.abs(np.log(near)))]) if near.size \
            else np.inf
        out["gain_margin"] = gbind
        out["gain_margin_dB"] = float(20 * np.log10(gbind)) if np.isfinite(
            gbind) else np.inf
        out["phase_crossovers"] = [float(w) for w in wpc]
        binding = np.flatnonzero(gm == gbind)
        out["phase_crossover"] = float(wpc[binding[0]]) if binding.size \
            else np.nan
        k = int(np.argmin(np.abs(pm))) if pm.size else None
        out["phase_margin"] = float(pm[k]) if k is not None else np.inf
        out["gain_crossovers"] = [float(w) for w in wgc]
        out["gain_crossover"] = float(wgc[k]) if k is not None else np.nan
        # a delay τ turns L(jω_k) clockwise by ω_k τ; the closed loop is
        # lost when a gain crossover reaches −1, i.e. after a turn of
        # PM_k mod 360° (a crossover with PM_k < 0 in a stable,
        # conditionally stable loop needs PM_k + 360°)
        delays = [(np.deg2rad(p % 360.0) / w, w) for p, w in zip(pm, wgc)
                  if w > 0]
        if not stable:
            out["delay_margin"] = 0.0
            out["delay_margin_frequency"] = None
        elif delays:
            dm, wk = min(delays)
            out["delay_margin"] = float(dm)
            out["delay_margin_frequency"] = float(wk)
        else:
            out["delay_margin"] = np.inf
            out["delay_margin_frequency"] = None
    # one frequency response serves both MIMO margins
    M = _balanced_matrix(L, omega)[1]
    dm = _alpha(_size(M, "diagonal"))
    out["disk_margin"] = dm
    if L.ninputs > 1:
        out["disk_margin_full"] = _alpha(_size(M, "full"))
    # balanced (skew 0) disk: gains in [(1−α/2)/(1+α/2), (1+α/2)/(1−α/2)]
    # and phases ±2 atan(α/2)
    half = dm / 2
    dgm = float((1 + half) / (1 - half)) if half < 1 else np.inf
    out["disk_gain_margin"] = dgm
    out["disk_gain_margin_dB"] = float(20 * np.log10(dgm))
    out["disk_phase_margin"] = float(np.degrees(2 * np.arctan(half)))
    return out


def crossovers(L, omega=None):
    """Gain and phase crossovers of a SISO loop, from its frequency response.

    Sign changes of log|L(jω)| (gain crossovers) and of Im L(jω) with
    Re L < 0 (phase crossovers, including ω = 0 when L(0) is finite and
    negative) are bracketed on the grid and refined with Brent's method
    on the state-space frequency response.

    `control.stability_margins` on a StateSpace works on a polynomial
    form; on the AHV's 60-state frozen loops it reports spurious phase
    crossovers (five at 0–0.08 rad/s where L(jω) is far from real, for
    the φ loop at the rigid trim with adaptation live), so iictrl uses
    this instead (equal to `stability_margins` on low-order loops,
    tested).

    Parameters
    ----------
    L : StateSpace or TransferFunction
        SISO.
    omega : array_like, optional
        Bracketing grid [rad/s], increasing (default 4000 points,
        1e-4..1e4); two crossings within one grid cell are not resolved.

    Returns
    -------
    w_gc : ndarray
        Gain crossovers [rad/s].
    pm : ndarray
        Phase margins there, 180° + ∠L wrapped to (−180°, 180°] [deg].
    w_pc : ndarray
        Phase crossovers [rad/s].
    gm : ndarray
        Gain margins there, 1/``|L(jω)|`` [-].
    """
    from scipy.optimize import brentq
    w = np.logspace(-4, 4, 4000) if omega is None else np.asarray(omega,
                                                                  float)
    if w.ndim != 1 or w.size < 2 or not np.all(np.diff(w) > 0) or w[0] <= 0:
        raise ValueError("omega must be an increasing 1-D grid of positive "
                         "frequencies [rad/s] with at least 2 points")

    def resp(x):                      # x = log ω
        return complex(np.squeeze(L(1j * np.exp(x))))
    H = np.squeeze(np.asarray(L(1j * w)))
    x = np.log(w)
    lm = np.log(np.abs(H))
    w_gc = []
    for k in np.nonzero(np.sign(lm[:-1]) != np.sign(lm[1:]))[0]:
        if np.isfinite(lm[k]) and np.isfinite(lm[k + 1]):
            w_gc.append(np.exp(brentq(lambda z: np.log(abs(resp(z))),
                                      x[k], x[k + 1], xtol=1e-14)))
    w_pc = []
    im = H.imag
    for k in np.nonzero(np.sign(im[:-1]) != np.sign(im[1:]))[0]:
        if H.real[k] < 0 or H.real[k + 1] < 0:
            z = brentq(lambda z: resp(z).imag, x[k], x[k + 1], xtol=1e-14)
            if resp(z).real < 0:
                w_pc.append(np.exp(z))
    import warnings
    try:
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            h0 = complex(np.squeeze(L(0.0)))
        if np.isfinite(h0) and h0.real < 0 and abs(h0.imag) <= 1e-12 * abs(
                h0):
            w_pc.insert(0, 0.0)
    except (np.linalg.LinAlgError, ValueError, ZeroDivisionError):
        pass                         # a pole at s = 0: no DC crossing
    w_gc, w_pc = np.array(w_gc), np.array(w_pc)
    pm = np.array([(np.degrees(np.angle(complex(np.squeeze(L(1j * wk)))))
                    + 360.0) % 360.0 - 180.0 for wk in w_gc])
    pm = np.where(pm <= -180.0, pm + 360.0, pm)
    gm = np.array([1.0 / abs(complex(np.squeeze(L(1j * wk))))
                   for wk in w_pc])
    return w_gc, pm, w_pc, gm


def disk_margin(L: ct.StateSpace, omega: ArrayLike,
                structure: str = "diagonal") -> float:
    """Balanced (skew 0) disk margin α of a SISO or MIMO loop.

    With S = (I + L)⁻¹, T = L(I + L)⁻¹ and M(jω) = ½(S − T) on the grid
    `omega` [rad/s]:

    * SISO: α = 1 / max_ω ``|M(jω)|``.
    * MIMO, ``structure='diagonal'`` (default): the multiloop margin, for
      independent simultaneous gain and phase variations in every loop
      (a diagonal complex perturbation at the broken inputs):
      α = 1 / max_ω μ(M(jω)), with μ computed as
      inf_D σ̄(D M D⁻¹) over positive diagonal D. The bound is exact for
      up to three loops (and an upper bound on μ, so α is conservative,
      beyond). It does not depend on the units of the channels. This is
      what python-control's `disk_margins` computes with slycot's
      ``ab13md`` (tested when slycot is installed); here without slycot.
    * MIMO, ``structure='full'``: α = 1 / max_ω σ̄(M(jω)), a full complex
      perturbation that also couples the channels. It is never larger
      than the diagonal margin and depends on the channels' units (a
      rescaled input changes it).

    Parameters
    ----------
    L : StateSpace
        Square loop transfer function.
    omega : array_like
        Frequencies [rad/s].
    structure : {'diagonal', 'full'}, optional
        Perturbation structure of a MIMO loop (ignored for SISO).

    Returns
    -------
    float
        α [-] (inf when M vanishes on the grid). Grid points where L(jω)
        is not finite (a pole on the imaginary axis) are skipped.
    """
    _check_structure(structure)
    return _alpha(_size(_balanced_matrix(L, omega)[1], structure))


def balanced_sensitivity(L, omega, structure="diagonal"):
    """Size of M(jω) = ½(S − T) over frequency, whose peak sets the disk
    margin (:func:`disk_margin`).

    Parameters
    ----------
    L : StateSpace
        Square loop transfer function.
    omega : array_like
        Frequencies [rad/s].
    structure : {'diagonal', 'full'}, optional
        MIMO: μ(M) for independent perturbations in every loop, or σ̄(M);
        SISO: ``|M|`` either way.

    Returns
    -------
    omega : ndarray
        The frequencies [rad/s] where L(jω) is finite.
    size : ndarray
        μ(M(jω)) or σ̄(M(jω)) [-] there.
    """
    _check_structure(structure)
    w, M = _balanced_matrix(L, omega)
    return w, _size(M, structure)


def _check_structure(structure):
    if structure not in ("diagonal", "full"):
        raise ValueError(f"structure must be 'diagonal' or 'full', got "
                         f"{structure!r}")


def _balanced_matrix(L, omega):
    """The grid points [rad/s] where L(jω) is finite and M = ½(S − T)
    there, stacked (frequencies, n, n)."""
    omega = np.asarray(omega, float)
    resp = L(1j * omega)
    H = np.asarray(resp).reshape(L.noutputs, L.ninputs, -1)
    H = np.moveaxis(H, 2, 0)                       # (frequencies, n, n)
    n = H.shape[1]
    # a pole of L on the imaginary axis at a grid point gives no finite
    # response there; that point is skipped (|L| → ∞ is far from −1)
    finite = np.all(np.isfinite(H), axis=(1, 2))
    if not finite.any():
        raise ValueError("omega: L(jω) is not finite at any grid point")
    H = H[finite]
    S = np.linalg.inv(np.eye(n) + H)
    return omega[finite], 0.5 * (S - H @ S)


def _size(M, structure):
    """μ(M) (structure 'diagonal', MIMO) or σ̄(M) per frequency."""
    if M.shape[1] == 1 or structure == "full":
        return _sigma_max(M)
    return _mu_diagonal(M)


def _alpha(size):
    """Disk margin α = 1 / max size (inf when M vanishes)."""
    worst = float(np.max(size))
    return float(1.0 / worst) if worst > 0 else np.inf


def _sigma_max(M):
    return np.linalg.norm(M, 2, axis=(-2, -1))


def _mu_diagonal(M, iterations=60):
    """inf over positive diagonal D of σ̄(D M D⁻¹), for a stack of square
    matrices M (frequencies, n, n).

    σ̄(e^X M e^−X) is convex in the diagonal X (Sezginer and Overton), so
    a golden-section search on log d is exact for two loops (vectorized
    over frequencies); more loops use a coordinate search, cycle by cycle,
    on the same convex function.
    """
    n = M.shape[1]
    logd = np.zeros((M.shape[0], n))
    # start at the scaling that balances the off-diagonal moduli (Osborne)
    off = np.abs(M)
    for i in range(1, n):
        num, den = off[:, i, 0], off[:, 0, i]
        ok = (num > 0) & (den > 0)
        logd[ok, i] = -0.5 * np.log(num[ok] / den[ok])
    golden = (np.sqrt(5.0) - 1.0) / 2.0

    def value(ld):
        d = np.exp(ld)
        return _sigma_max(d[:, :, None] * M / d[:, None, :])

    for _ in range(1 if n == 2 else 4):
        for i in range(1, n):
            lo, hi = logd[:, i] - 25.0, logd[:, i] + 25.0
            a = hi - golden * (hi - lo)
            b = lo + golden * (hi - lo)

            def at(x):
                ld = logd.copy()
                ld[:, i] = x
                return value(ld)

            fa, fb = at(a), at(b)
            for _ in range(iterations):
                left = fa < fb
                hi = np.where(left, b, hi)
                lo = np.where(left, lo, a)
                a_new = hi - golden * (hi - lo)
                b_new = lo + golden * (hi - lo)
                a, b = a_new, b_new
                fa, fb = at(a), at(b)
            logd[:, i] = 0.5 * (lo + hi)
    return np.minimum(value(logd), _sigma_max(M))


def frozen_loop(sys: ct.InterconnectedSystem, x_op: ArrayLike,
                u_op: ArrayLike, mode: str, cut: Sequence[str] | None = None,
                t: float = 0.0) -> tuple:
    """Rebuild a closed loop with frozen controllers (and broken inputs).

    Parameters
    ----------
    sys : OrderedInterconnectedSystem
        A loop made by :func:`~iictrl.wiring.closed_loop`.
    x_op, u_op : array_like
        Operating point of `sys` (states, inputs).
    mode : {'integrators', 'estimates', 'none'}
        Freezing of every I&I controller block (``'none'``: the blocks are
        left adaptive).
    cut : dict, optional
        ``{'block.input': 'injected name'}`` to break the loop there.
    t : float, optional
        Time of the operating point [s].

    Returns
    -------
    frozen : OrderedInterconnectedSystem
        Same states (order and names) as `sys`; inputs those of `sys`
        plus the injected ones.
    x_op, u_op : ndarray
        Its operating point (the injected inputs at the value of the
        signal they replace).
    """
    wiring = getattr(sys, "wiring", None)
    if wiring is None:
        raise TypeError("sys must be made by iictrl.closed_loop")
    from .wiring import rebuild
    if mode not in LINEARIZATIONS:
        raise ValueError(f"mode must be one of {LINEARIZATIONS}, got "
                         f"{mode!r}")
    x_op = np.asarray(x_op, float)
    u_op = np.asarray(u_op, float)
    ulist, ylist = sys._compute_static_io(t, x_op, u_op)
    blocks = []
    for blk, io, so in zip(sys.syslist, sys.input_offset, sys.state_offset):
        if mode != "none" and find_law(blk) is not None:
            # a new nlsys: direct feedthrough by default, like the original
            blk = freeze_at(blk, mode, x_op[so:so + blk.nstates],
                            ulist[io:io + blk.ninputs])
        blocks.append(blk)
    cut = dict(cut or {})
    frozen = rebuild(sys, blocks, cut=cut, name=f"{sys.name}_frozen")
    extra = []
    for key, ext in cut.items():
        bname, inp = key.split(".", 1)
        j = [b.name for b in sys.syslist].index(bname)
        blk = sys.syslist[j]
        extra.append(ulist[sys.input_offset[j] + blk.input_labels.index(inp)])
    u_new = np.concatenate([u_op, extra]) if extra else u_op
    return frozen, x_op, u_new


def cut_loop_transfers(sys: ct.InterconnectedSystem, cuts: Sequence[str],
                       x_op: ArrayLike, u_op: ArrayLike,
                       mode: str = "integrators") -> dict:
    """Frozen loop transfer functions of a loop broken at block inputs,
    one SISO loop per cut.

    Parameters
    ----------
    sys : OrderedInterconnectedSystem
        A loop made by :func:`~iictrl.wiring.closed_loop`.
    cuts : sequence of str
        Block inputs ``'block.input'``: each breaks the loop there; the
        signal returned is the one that drove it (its alias in the
        loop's wiring, else the signal of the same name).
    x_op, u_op : array_like
        Operating point of `sys` (states, inputs).
    mode : {'integrators', 'estimates', 'none'}
        Freezing of the controllers (:func:`frozen_loop`).

    Returns
    -------
    dict
        ``{cut: StateSpace L(s)}`` (:func:`loop_transfer`; its input is
        ``'<input>_injected'``).

    Raises
    ------
    ValueError
        A cut that is not a block input, or whose driving signal is not
        an output of `sys`; and as :func:`loop_transfer` raises.
    """
    aliases = (getattr(sys, "wiring", None) or {}).get("aliases") or {}
    known = [f"{b.name}.{i}" for b in sys.syslist for i in b.input_labels]
    loops = {}
    for cut in cuts:
        if cut not in known:
            raise ValueError(f"cut {cut!r} is not a block input; block "
                             f"inputs are {known}")
        inp = cut.partition(".")[2]
        returned = aliases.get(cut, aliases.get(inp, inp))
        if returned not in sys.output_labels:
            raise ValueError(f"cut {cut!r}: the signal that drives it, "
                             f"{returned!r}, is not an output of the loop")
        injected = f"{inp}_injected"
        fr, xo, uo = frozen_loop(sys, x_op, u_op, mode, cut={cut: injected})
        loops[cut] = loop_transfer(fr, xo, uo, [injected], [returned])
    return loops


def state_at(resp, t):
    """Closed-loop state and input of a simulated response at time `t`.

    Use it to linearize at a point of a run (for example after the Fig. 5
    manoeuvre has converged) rather than at a trim.

    Parameters
    ----------
    resp : TimeResponseData
        From :func:`~iictrl.simulation.simulate` or
        `control.input_output_response`.
    t : float
        Time [s], within the simulated interval.

    Returns
    -------
    x, u : ndarray
        States and inputs at `t`, linearly interpolated between samples
        (exact at a sample time).
    """
    T = np.asarray(resp.time, float)
    t = float(t)
    if not T[0] <= t <= T[-1]:
        raise ValueError(f"t must lie in [{T[0]:g}, {T[-1]:g}] s (the "
                         f"simulated interval), got {t!r}")
    X = np.atleast_2d(resp.states)
    U = np.atleast_2d(resp.inputs)
    x = np.array([np.interp(t, T, row) for row in X])
    u = np.array([np.interp(t, T, row) for row in U])
    return x, u


#: How :func:`margins_along` ranks each metric: 'min' (smaller is worse),
#: 'max' (larger is worse: a lower gain margin in dB, negative, is worse
#: the closer it is to 0; so is a closed-loop pole further right).
ALONG_WORST = {"gain_margin_lower_dB": "max", "gain_margin_upper_dB": "min",
               "phase_margin": "min", "delay_margin": "min",
               "disk_margin": "min", "disk_gain_margin_dB": "min",
               "disk_phase_margin": "min", "disk_margin_full": "min",
               "closed_loop_max_real_pole": "max"}


def margins_along(resp, times, transfers, omega=None, limits=None):
    """Frozen-loop margins at instants of a run, and the worst of each.

    The margins of a settled point say nothing about the manoeuvre that
    led there: with the estimates moving and the commands changing, the
    frozen loop at an instant of the transient can have less margin, or
    be unstable. This freezes the loop at each instant of `times`
    (:func:`state_at`) and takes its margins (:func:`loop_margins`).

    Parameters
    ----------
    resp : TimeResponseData
        A run of the loop, with its states and inputs.
    times : sequence of float
        Instants [s] within the run.
    transfers : callable or mapping
        ``transfers(x_op, u_op) -> {name: L(s)}``, the loop transfers at a
        point (for example ``lambda x, u: cut_loop_transfers(loop,
        ['plant.u'], x, u)``): an instant where it raises ValueError (a
        command filter at a limit, :func:`loop_transfer`) is skipped as a
        whole. Or ``{name: f(x_op, u_op) -> L(s)}``: each loop on its own,
        skipped alone.
    omega : array_like, optional
        Frequencies of the disk margins [rad/s] (default
        :func:`loop_margins`'s).
    limits : callable, optional
        ``limits(x_op, u_op) -> list`` of the limits active at a point
        (for example ``lambda x, u: active_limits(loop, x, u)``, see
        :func:`~iictrl.filters.active_limits`), recorded per instant.

    Returns
    -------
    dict
        ``times`` (the instants given); ``loops``: ``{name: {'t': [...],
        metric: [value per instant it was evaluated]}}`` for the metrics
        of :data:`ALONG_WORST` and ``closed_loop_stable``; ``worst``:
        ``{name: {metric: {'value', 't'}}}`` (ranked as
        :data:`ALONG_WORST` says) and ``closed_loop_stable`` {'value':
        all stable, 't': the first unstable instant or None};
        ``skipped``: ``[{'t', 'loop', 'reason'}]`` (``loop`` None: the
        whole instant); ``limits``: ``[{'t', 'active'}]`` when `limits`
        is given.
    """
    times = [float(t) for t in times]
    if not times:
        raise ValueError("times must hold at least one instant [s]")
    per_loop = isinstance(transfers, Mapping)
    if not (per_loop or callable(transfers)):
        raise TypeError(f"transfers must be a function (x_op, u_op) -> "
                        f"{{name: L}} or {{name: f(x_op, u_op)}}, got "
                        f"{transfers!r}")
    loops, skipped, active = {}, [], []
    for t in times:
        x_op, u_op = state_at(resp, t)
        if limits is not None:
            active.append({"t": t, "active": list(limits(x_op, u_op))})
        if per_loop:
            Ls = {}
            for name, f in transfers.items():
                try:
                    Ls[name] = f(x_op, u_op)
                except ValueError as exc:
                    skipped.append({"t": t, "loop": name,
                                    "reason": str(exc)})
        else:
            try:
                Ls = transfers(x_op, u_op)
            except ValueError as exc:
                skipped.append({"t": t, "loop": None, "reason": str(exc)})
                continue
        for name, L in Ls.items():
            try:
                m = loop_margins(L, omega)
            except ValueError as exc:             # an identically zero L
                skipped.append({"t": t, "loop": name, "reason": str(exc)})
                continue
            if "gain_margin_lower" in m:                # SISO
                m["gain_margin_lower_dB"] = _db(m["gain_margin_lower"])
                m["gain_margin_upper_dB"] = _db(m["gain_margin_upper"])
            rows = loops.setdefault(name, {k: [] for k in (
                "t", *ALONG_WORST, "closed_loop_stable")})
            rows["t"].append(t)
            for k in rows:
                if k != "t":
                    rows[k].append(m.get(k, float("nan")))
    worst = {}
    for name, rows in loops.items():
        w = {}
        for k, how in ALONG_WORST.items():
            v = np.asarray(rows[k], float)
            if not np.isfinite(v).any():
                continue
            j = int(np.nanargmin(v) if how == "min" else np.nanargmax(v))
            w[k] = {"value": float(v[j]), "t": rows["t"][j]}
        stable = [bool(b) for b in rows["closed_loop_stable"]]
        w["closed_loop_stable"] = {
            "value": all(stable),
            "t": None if all(stable) else rows["t"][stable.index(False)]}
        worst[name] = w
    out = {"times": times, "loops": loops, "worst": worst,
           "skipped": skipped}
    if limits is not None:
        out["limits"] = active
    return out


def refine_equilibrium(sys, x_guess, u_op, tol=1e-8, passes=4):
    """Equilibrium of `sys` near `x_guess` with the inputs held at `u_op`.

    A Newton-type solve (`control.find_operating_point`, Powell's hybrid
    method, with a Levenberg–Marquardt pass when a pass makes no progress)
    from a guess, for
    example a simulated state (:func:`state_at`) or the equilibrium of a
    neighbouring design: much cheaper than simulating until the loop
    settles. With σ > 0 the adaptive loop's equilibrium is isolated; with
    σ = 0 the solver returns one point of the continuum.

    Parameters
    ----------
    sys : InputOutputSystem
    x_guess, u_op : array_like
        Initial guess of the states; inputs, held fixed.
    tol : float, optional
        Accepted max ``|ẋ|`` at the result [state units / s].
    passes : int, optional
        Solver restarts from the previous result before giving up.

    Returns
    -------
    x_eq : ndarray
    residual : float
        max ``|ẋ|`` at `x_eq`.

    Raises
    ------
    ValueError
        If the solve ends with max ``|ẋ|`` above `tol` (names the worst state).
    """
    x_guess = np.asarray(x_guess, float)
    u_op = np.asarray(u_op, float)
    x_eq = x_guess
    with np.errstate(over="ignore", invalid="ignore"):
        dx0 = np.asarray(sys.dynamics(0.0, x_guess, u_op), float)
    best = float(np.max(np.abs(dx0))) if dx0.size else 0.0
    if not np.isfinite(best):
        best = np.inf
    method, res, dx = "hybr", best, dx0
    for _ in range(passes):
        # find_operating_point stops at its solver's default tolerance;
        # restarting from its result tightens the residual
        try:
            # inputs held at u_op: a root of the dynamics only; the solver
            # may try states where the model overflows (exp of the
            # atmosphere far off the trim): those give a failed solve
            with np.errstate(over="ignore", invalid="ignore"):
                # the solver's own step tolerance far below its default
                # (1.5e-8 relative): at the default it stops, converged,
                # where the fast filter states still have |ẋ| ~ 1e-9
                # (the MDS loop from its Fig. 2 end state), and a restart
                # from there makes no progress
                op = ct.find_operating_point(sys, x_eq, u_op,
                                             root_method=method,
                                             root_kwargs={"tol": 1e-13})
        except SimulationError as exc:
            raise ValueError(f"no equilibrium of {sys.name} found near "
                             f"x_guess: the solver stepped where the loop "
                             f"is not defined ({exc})") from exc
        if op.states is None:
            # python-control returns no point when its solver fails
            if method == "hybr":
                method = "lm"
                continue
            msg = " ".join(str(getattr(op.result, "message", "")).split())
            raise ValueError(f"no equilibrium of {sys.name} found near "
                             f"x_guess: the solver failed ({msg})")
        x_eq = np.asarray(op.states, float)
        dx = np.asarray(sys.dynamics(0.0, x_eq, u_op), float)
        res = float(np.max(np.abs(dx))) if dx.size else 0.0
        if res <= tol:
            break
        # Powell's hybrid method can stall where the loop has a kink (a
        # limit, a σ-leakage direction 1000x slower than the rest: seen
        # with SciPy 1.17 from the end of the MDS Fig. 2 run); the next
        # pass then takes Levenberg–Marquardt, and after it Powell again
        method = "lm" if method == "hybr" and not res < best else "hybr"
        best = min(best, res)
    if not res <= tol:
        j = int(np.argmax(np.abs(dx)))
        raise ValueError(
            f"no equilibrium of {sys.name} found near x_guess: max |dx/dt| "
            f"= {res:.3g} > tol = {tol:g} (state {sys.state_labels[j]!r})")
    return x_eq, res


#: Column order of :func:`margins_table` (after ``loop`` and the labels).
TABLE_COLUMNS = ("gain_margin_dB", "gain_margin_lower_dB",
                 "gain_margin_upper_dB", "phase_margin", "delay_margin",
                 "disk_margin", "disk_gain_margin_dB", "disk_phase_margin",
                 "disk_margin_full", "gain_crossover_max",
                 "phase_crossover_min",
                 "open_loop_unstable_poles", "closed_loop_max_real_pole",
                 "closed_loop_stable")


class MarginsTable(list):
    """Rows of :func:`margins_table` (a list of dicts)."""

    def to_dataframe(self):
        """The rows as a `pandas.DataFrame` (needs pandas)."""
        from .frames import to_dataframe
        return to_dataframe(list(self))


def margins_table(margins: Mapping[str, dict], **labels) -> MarginsTable:
    """Flatten margins into rows, one per loop break.

    Parameters
    ----------
    margins : dict
        ``{loop name: dict from loop_margins}`` (other entries, for
        example ``operating_point_residual``, are skipped).
    **labels
        Constant columns prepended to every row (case, freezing, σ, ...).

    Returns
    -------
    list of dict
        Rows with keys ``loop``, the labels, then :data:`TABLE_COLUMNS`:
        ``gain_margin_dB`` (binding), ``gain_margin_lower_dB`` and
        ``gain_margin_upper_dB`` [dB] (−inf / inf when there is none),
        ``phase_margin`` [deg],
        ``delay_margin`` [s], disk margins (α [-], [dB], [deg]),
        ``disk_margin_full`` [-] (MIMO only, NaN otherwise),
        ``gain_crossover_max`` [rad/s] (the highest gain crossover) and
        ``phase_crossover_min`` [rad/s] (the lowest phase crossover; NaN
        when there is none or the loop is MIMO), the open-loop unstable
        pole count, the largest real part of the closed-loop poles [1/s]
        and ``closed_loop_stable`` (see :func:`loop_margins`). A
        :class:`MarginsTable`, a list whose
        :meth:`~MarginsTable.to_dataframe` gives a `pandas.DataFrame`.
    """
    rows = MarginsTable()
    for name, m in margins.items():
        if not isinstance(m, dict) or "disk_margin" not in m:
            continue
        row = {"loop": name, **labels}
        gc = m.get("gain_crossovers") or []
        pc = m.get("phase_crossovers") or []
        vals = {
            "gain_margin_dB": m.get("gain_margin_dB"),
            "gain_margin_lower_dB": _db(m.get("gain_margin_lower")),
            "gain_margin_upper_dB": _db(m.get("gain_margin_upper")),
            "phase_margin": m.get("phase_margin"),
            "delay_margin": m.get("delay_margin"),
            "disk_margin": m["disk_margin"],
            "disk_gain_margin_dB": m["disk_gain_margin_dB"],
            "disk_phase_margin": m["disk_phase_margin"],
            "disk_margin_full": m.get("disk_margin_full"),
            "gain_crossover_max": max(gc) if gc else math.nan,
            "phase_crossover_min": min(pc) if pc else math.nan,
            "open_loop_unstable_poles": m["open_loop_unstable_poles"],
            "closed_loop_max_real_pole": m["closed_loop_max_real_pole"],
            "closed_loop_stable": m["closed_loop_stable"],
        }
        for k in TABLE_COLUMNS:
            v = vals[k]
            row[k] = math.nan if v is None else v
        rows.append(row)
    return rows


def _db(gain):
    """20 log10 of a gain factor; 0 -> -inf; None stays None (MIMO)."""
    if gain is None:
        return None
    return -math.inf if gain == 0 else 20.0 * math.log10(gain)


def jsonable(obj):
    """Copy of `obj` that `json.dumps` writes as standard JSON.

    JSON has no infinities or NaN: ±inf becomes the string ``"inf"`` /
    ``"-inf"`` and NaN becomes ``null``; numpy scalars and arrays become
    Python numbers and lists; complex numbers ``{"re": .., "im": ..}``.
    """
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return [jsonable(v) for v in obj.tolist()]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (complex, np.complexfloating)):
        return {"re": jsonable(obj.real), "im": jsonable(obj.imag)}
    if isinstance(obj, (float, np.floating)):
        x = float(obj)
        if math.isnan(x):
            return None
        if math.isinf(x):
            return "inf" if x > 0 else "-inf"
        return x
    return obj


def sweep_configurations(sigma_scales, r_scales, freezes, grid=False):
    """(sigma_scale, r_scale) pairs of a σ/r margin sweep, validated.

    Parameters
    ----------
    sigma_scales : sequence of float
        Factors on σ, each finite and >= 0 (0: the pure law).
    r_scales : sequence of float
        Factors on r, each finite and > 0.
    freezes : sequence of str
        Each from :data:`LINEARIZATIONS` (checked here).
    grid : bool
        False: one factor at a time around (1, 1); True: the full grid.

    Returns
    -------
    list of tuple
    """
    for fz in freezes:
        if fz not in LINEARIZATIONS:
            raise ValueError(f"freezes: each must be one of "
                             f"{LINEARIZATIONS}, got {fz!r}")
    for val in sigma_scales:
        if not (np.isfinite(val) and val >= 0):
            raise ValueError(f"sigma_scales: each must be finite and >= 0, "
                             f"got {val!r}")
    for val in r_scales:
        if not (np.isfinite(val) and val > 0):
            raise ValueError(f"r_scales: each must be finite and > 0, got "
                             f"{val!r}")
    if grid:
        return [(float(a), float(b)) for a in sigma_scales for b in r_scales]
    configs = [(float(a), 1.0) for a in sigma_scales]
    configs += [(1.0, float(b)) for b in r_scales
                if (1.0, float(b)) not in configs]
    return configs


def sweep_rows(configs, freezes, point, margins, settled_tol=None,
               lost=()):
    """Rows of a σ/r margin sweep (shared by the AHV and MDS sweeps).

    Parameters
    ----------
    configs : list of (sigma_scale, r_scale)
        From :func:`sweep_configurations`.
    freezes : sequence of str
    point : callable
        ``point(sigma_scale, r_scale) -> (sys, x_op, u_op, residual)``.
    margins : callable
        ``margins(freeze, point) -> {loop: margins}``.
    settled_tol : float, optional
        If given, each row gets ``status`` 'ok' or 'not settled'
        (residual above it).
    lost : tuple of exception types
        Errors of `point` recorded as one row with status 'lost' and the
        ``reason`` (others propagate).

    Returns
    -------
    list of dict
        :func:`margins_table` rows with ``sigma_scale``, ``r_scale``,
        ``freeze`` (and ``status``) and ``residual``.
    """
    rows = []
    for ss, rs in configs:
        labels = {"sigma_scale": float(ss), "r_scale": float(rs)}
        try:
            pt = point(ss, rs)
        except lost as exc:
            rows.append({"loop": None, **labels, "freeze": None,
                         "status": "lost", "residual": np.nan,
                         "reason": str(exc)})
            continue
        extra = {} if settled_tol is None else {
            "status": "ok" if pt[3] <= settled_tol else "not settled"}
        for fz in freezes:
            rows += margins_table(margins(fz, pt), **labels, freeze=fz,
                                  **extra, residual=pt[3])
    return rows
