"""Frozen-parameter loop analysis: freezing, broken loops, margins.

An adaptive loop has no classical margins. The practitioner's substitute:
fix the adaptation at an operating point, linearize, and read gain, phase,
disk and delay margins at the actuator inputs. Two freezings:

* ``'integrators'``: dθ̂/dt := 0 while β = rΦx̄ stays in the loop. The
  estimate θ̂ + β still reacts, instantly, to x̄: this is the I&I
  controller's proportional action, and part of the loop's dynamics.
* ``'estimates'``: θ̂ + β held at its operating-point value: the
  certainty-equivalence controller with fixed parameters.

Loops are broken by name (:func:`~iictrl.wiring.closed_loop`, ``cut=``)
and linearized with `control.linearize`; :func:`loop_margins` reads the
margins. (Issue 5 is not finished: the margin sweep over σ and r with its
notebook is still to come.)
"""

import copy

import numpy as np
import control as ct

from .backstepping import controller_law, find_law

__all__ = ["freeze_at", "frozen_loop", "loop_transfer", "loop_margins",
           "disk_margin", "FREEZINGS"]

FREEZINGS = ("integrators", "estimates")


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
    frozen._cache_key = None
    frozen.freeze = mode
    steps = law.evaluate(0.0, np.asarray(x_block, float),
                         np.asarray(u_block, float))
    frozen.frozen_estimates = [np.array(q["theta_est"]) for q in steps]
    sys = ct.nlsys(frozen.update, frozen.output, inputs=block.input_labels,
                   outputs=block.output_labels, states=block.state_labels,
                   name=block.name)
    return sys


def loop_transfer(sys_open, x_op, u_op, inject, returned):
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

    Returns
    -------
    StateSpace
        L(s), inputs `inject`, outputs `returned`.
    """
    lin = ct.linearize(sys_open, x_op, u_op, copy_names=True)
    i_in = [lin.input_labels.index(n) for n in inject]
    i_out = [lin.output_labels.index(n) for n in returned]
    G = ct.ss(lin.A, lin.B[:, i_in], -lin.C[i_out, :], -lin.D[np.ix_(
        i_out, i_in)], inputs=list(inject), outputs=list(returned),
        states=lin.state_labels, name="L")
    return G


def loop_margins(L, omega=None):
    """Gain, phase, disk and delay margins of a loop transfer function.

    Parameters
    ----------
    L : StateSpace
        SISO (loop-at-a-time) or MIMO loop transfer function.
    omega : array_like, optional
        Frequency grid [rad/s] for the disk margins (default 1e-3..1e3).

    Returns
    -------
    dict
        ``open_loop_unstable_poles`` (count) and
        ``closed_loop_max_real_pole`` [1/s] (the margins below describe a
        stable loop only when it is < 0). SISO: ``gain_margin`` [-] (and
        ``gain_margin_dB``), ``phase_margin``
        [deg], ``gain_crossover`` and ``phase_crossover`` [rad/s],
        ``delay_margin`` [s] = min over gain crossovers of PM_k/ω_k (0
        if the closed loop is unstable or some PM_k <= 0),
        ``disk_margin`` α (balanced, :func:`disk_margin`),
        ``disk_gain_margin`` [-] (and in dB), ``disk_phase_margin``
        [deg]. MIMO: the
        disk margins only (simultaneous perturbations of all channels).
    """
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
    if L.ninputs == 1 and L.noutputs == 1:
        gm, pm, sm, wpc, wgc, wms = ct.stability_margins(L, returnall=True)
        gm, pm = np.atleast_1d(gm), np.atleast_1d(pm)
        wpc, wgc = np.atleast_1d(wpc), np.atleast_1d(wgc)
        gmin = float(np.min(gm)) if gm.size else np.inf
        out["gain_margin"] = gmin
        out["gain_margin_dB"] = float(20 * np.log10(gmin)) if np.isfinite(
            gmin) and gmin > 0 else None
        out["phase_crossover"] = [float(w) for w in wpc]
        k = int(np.argmin(np.abs(pm))) if pm.size else None
        out["phase_margin"] = float(pm[k]) if k is not None else np.inf
        out["gain_crossover"] = [float(w) for w in wgc]
        # a crossover with PM_k <= 0 (or an unstable closed loop) leaves
        # no delay margin
        delays = [max(np.deg2rad(p), 0.0) / w for p, w in zip(pm, wgc)
                  if w > 0]
        if not stable:
            out["delay_margin"] = 0.0
        else:
            out["delay_margin"] = float(min(delays)) if delays else np.inf
    dm = disk_margin(L, omega)
    out["disk_margin"] = dm
    # balanced (skew 0) disk: gains in [(1−α/2)/(1+α/2), (1+α/2)/(1−α/2)]
    # and phases ±2 atan(α/2)
    half = dm / 2
    dgm = float((1 + half) / (1 - half)) if half < 1 else np.inf
    out["disk_gain_margin"] = dgm
    out["disk_gain_margin_dB"] = float(20 * np.log10(dgm))
    out["disk_phase_margin"] = float(np.degrees(2 * np.arctan(half)))
    return out


def disk_margin(L, omega):
    """Balanced (skew 0) disk margin α = 1 / max_ω σ̄(½(S − T)).

    S = (I + L)⁻¹, T = L(I + L)⁻¹, on the grid `omega` [rad/s]; works for
    SISO and MIMO loops without slycot (python-control's
    `disk_margins` needs slycot for MIMO; for SISO the two agree, tested).
    """
    resp = L(1j * np.asarray(omega, float))
    H = np.asarray(resp).reshape(L.noutputs, L.ninputs, -1)
    n = H.shape[0]
    worst = 0.0
    eye = np.eye(n)
    for k in range(H.shape[2]):
        Lk = H[:, :, k]
        S = np.linalg.inv(eye + Lk)
        T = Lk @ S
        worst = max(worst, np.linalg.norm(0.5 * (S - T), 2))
    return float(1.0 / worst) if worst > 0 else np.inf


def frozen_loop(sys, x_op, u_op, mode, cut=None, t=0.0):
    """Rebuild a closed loop with frozen controllers (and broken inputs).

    Parameters
    ----------
    sys : OrderedInterconnectedSystem
        A loop made by :func:`~iictrl.wiring.closed_loop`.
    x_op, u_op : array_like
        Operating point of `sys` (states, inputs).
    mode : {'integrators', 'estimates'}
        Freezing of every I&I controller block.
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
    wiring = getattr(sys, "_iictrl_wiring", None)
    if wiring is None:
        raise TypeError("sys must be made by iictrl.closed_loop")
    from .wiring import closed_loop
    x_op = np.asarray(x_op, float)
    u_op = np.asarray(u_op, float)
    ulist, ylist = sys._compute_static_io(t, x_op, u_op)
    blocks = []
    for blk, io, so in zip(sys.syslist, sys.input_offset, sys.state_offset):
        if find_law(blk) is not None:
            # a new nlsys: direct feedthrough by default, like the original
            blk = freeze_at(blk, mode, x_op[so:so + blk.nstates],
                            ulist[io:io + blk.ninputs])
        blocks.append(blk)
    cut = dict(cut or {})
    frozen = closed_loop(blocks, aliases=wiring["aliases"],
                         inputs=wiring["inputs"], cut=cut,
                         name=f"{sys.name}_frozen")
    extra = []
    for key, ext in cut.items():
        bname, inp = key.split(".", 1)
        j = [b.name for b in sys.syslist].index(bname)
        blk = sys.syslist[j]
        extra.append(ulist[sys.input_offset[j] + blk.input_labels.index(inp)])
    u_new = np.concatenate([u_op, extra]) if extra else u_op
    return frozen, x_op, u_new
