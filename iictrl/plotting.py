"""Figures of the paper's studies (matplotlib).

Every helper draws into a figure and returns it: a new pyplot figure by
default (so a notebook's inline backend shows it), or the one passed as
`fig` (cleared first). No helper selects a matplotlib backend: that is the
caller's choice (the command line uses the non-interactive ``Agg``).
"""

import numpy as np

__all__ = ["plot_mds_figure", "plot_ahv_figure", "plot_loop_margins",
           "plot_margin_sweep", "plot_disturbance_estimates",
           "plot_law_montecarlo", "plot_worst_case",
           "plot_margins_along"]

def _new_figure(fig, figsize):
    """`fig`, cleared, or a new pyplot figure of `figsize` [in], with the
    constrained layout (room for titles, legends and the suptitle)."""
    if fig is None:
        import matplotlib.pyplot as plt
        fig = plt.figure(figsize=figsize)
    else:
        fig.clear()
    fig.set_layout_engine("constrained")
    return fig


_LAW_STYLE = {"sigma": dict(color="C0", label="I&I with σ-modification"),
              "pure": dict(color="C1", label="pure I&I", linestyle="--")}


def plot_mds_figure(responses, settings, title="", fig=None):
    """Four panels of Fig. 2/3: states, actuator, θ_1 and θ_2 estimates.

    Parameters
    ----------
    responses : dict
        ``{law: TimeResponseData}`` for 'sigma' and/or 'pure'.
    settings : MDSSettings
        Gives the limits and the true parameters drawn for reference.
    title : str, optional
        Figure title.
    fig : matplotlib.figure.Figure, optional
        Figure to draw into (cleared); default a new pyplot figure.

    Returns
    -------
    matplotlib.figure.Figure
    """

    fig = _new_figure(fig, (12, 8))
    axes = fig.subplots(2, 2, sharex=True)
    (ax_x, ax_u), (ax_t1, ax_t2) = axes
    truth = settings.true_parameters()
    first = True
    for law, resp in responses.items():
        st = _LAW_STYLE[law]
        t = resp.time
        y = resp.outputs
        lab = st["label"]
        kw = {k: val for k, val in st.items() if k != "label"}
        ax_x.plot(t, y["x1"], label=f"x1 ({lab})", **kw)
        ax_x.plot(t, y["x2"], alpha=0.6, label=f"x2 ({lab})",
                  **{**kw, "color": "C2" if law == "sigma" else "C3"})
        ax_u.plot(t, y["u_c"], label=lab, **kw)
        for j, (p, sym) in enumerate([("est_kp_m", "k_p/m"),
                                      ("est_kv_m", "k_v/m"),
                                      ("est_d_m", "d/m")]):
            ax_t1.plot(t, y[p], label=f"{sym} ({law})",
                       **{**kw, "color": f"C{j + 4}"})
        ax_t2.plot(t, y["est_inv_m"], label=lab, **kw)
        if first:
            ax_x.plot(t, y["x_d"], "k:", label="x_d (reference)")
            first = False
    for ax, lim, what in ((ax_x, settings.x2_limit, "|x_2c| limit"),
                          (ax_u, settings.u_limit, "|u_c| limit")):
        ax.axhline(lim, color="gray", lw=0.8, ls="-.", label=what)
        ax.axhline(-lim, color="gray", lw=0.8, ls="-.")
    for p, sym in (("est_kp_m", "k_p/m"), ("est_kv_m", "k_v/m"),
                   ("est_d_m", "d/m")):
        ax_t1.axhline(truth[p], color="k", lw=0.6, ls=":")
    ax_t2.axhline(truth["est_inv_m"], color="k", lw=0.6, ls=":",
                  label="true 1/m")
    ax_x.set(title="(a) states and reference", ylabel="x1 [m], x2 [m/s]")
    ax_u.set(title="(b) actuator", ylabel="u_c [N]")
    ax_t1.set(title="(c) estimates of θ_1 (dotted: true)",
              ylabel="θ̂_1 + β_1", xlabel="time [s]")
    ax_t2.set(title="(d) estimate of θ_2 = 1/m", ylabel="θ̂_2 + β_2 [1/kg]",
              xlabel="time [s]")
    for ax in axes.flat:
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    if title:
        fig.suptitle(title)
    return fig


_DEG = 180 / np.pi


def plot_ahv_figure(responses, settings, title="", fig=None):
    """Figs. 5/6 of the paper, both laws overlaid, in thirteen panels.

    (a) velocity V and (b) altitude h with their references and commands;
    (c) V − V_ref and (d) h − h_ref, the tracking errors against the
    filtered references (the ±1 ft/s and ±10 ft acceptance bands
    dotted), with the error against the command at the end in the
    legend; (e) γ, (f) α, (g) Q with their commands; (h) throttle φ and
    (i) elevator δe with their limits; (j) the flexible modes η
    (ILLUSTRATIVE data); (k)–(m) the adaptive terms of the velocity,
    flight-path and pitch loops as relative deviations (θ̂ + β − θ0)/|θ0|
    from the nominal values, summarised per law by a shaded band (the
    range over the loop's entries) and the entry that ends farthest from
    its nominal value.

    Parameters
    ----------
    responses : dict
        ``{law: TimeResponseData}`` ('sigma' and/or 'pure').
    settings : AHVSettings
    title : str, optional
    fig : matplotlib.figure.Figure, optional
        Figure to draw into (cleared); default a new pyplot figure.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.lines import Line2D
    from .plants import ahv_regressors as R
    from .plants.ahv import ACTUATOR_LIMITS, calibrate_flexible

    nominal = R.true_theta(calibrate_flexible())
    fig = _new_figure(fig, (13, 14))
    grid = fig.subplots(5, 3, sharex=True)
    legend_ax = grid[0, 2]
    legend_ax.axis("off")
    grid[1, 2].axis("off")
    err = grid[1, :2]
    ax = np.vstack([grid[:1], grid[2:]])     # the panels of before
    V_cmd = settings.V0 + settings.dV
    h_cmd = settings.h0 + settings.dh
    for law, resp in responses.items():
        st = _LAW_STYLE[law]
        kw = {k: v for k, v in st.items() if k != "label"}
        cmd_kw = {**kw, "color": "C2" if law == "sigma" else "C3",
                  "lw": 0.8, "alpha": 0.8}
        t, y = resp.time, resp.outputs
        ax[0, 0].plot(t, y["V"], **kw)
        ax[0, 1].plot(t, y["h"], **kw)
        for j, (sig, cmd) in enumerate((("gamma", "gamma_c"),
                                        ("alpha", "alpha_c"),
                                        ("Q", "Q_c"))):
            ax[1, j].plot(t, y[sig] * _DEG, **kw)
            ax[1, j].plot(t, y[cmd] * _DEG, **cmd_kw)
        ax[2, 0].plot(t, y["phi"], **kw)
        ax[2, 1].plot(t, y["delta_e"] * _DEG, **kw)
        for k in range(3):
            ax[2, 2].plot(t, y[f"eta{k + 1}"], lw=0.8,
                          **{**kw, "color": f"C{k + 4}"},
                          label=f"η{k + 1}" if law == next(iter(responses))
                          else None)
        for j, prefix in enumerate(("est_v_", "est_g_", "est_q_")):
            names = [n for n in resp.output_labels if n.startswith(prefix)]
            dev = np.array([(y[n] - nominal[n[4:]]) / abs(nominal[n[4:]])
                            for n in names])
            ax[3, j].fill_between(t, dev.min(axis=0), dev.max(axis=0),
                                  color=kw["color"], alpha=0.2, lw=0)
            far = int(np.argmax(np.abs(dev[:, -1])))
            ax[3, j].plot(t, dev[far], lw=0.9, **kw,
                          label=f"{st['label']}: farthest, "
                                f"{names[far][len(prefix):]}")
    t0 = next(iter(responses.values()))
    ax[0, 0].plot(t0.time, t0.outputs["V_ref"], "k:", lw=1)
    ax[0, 1].plot(t0.time, t0.outputs["h_ref"], "k:", lw=1)
    ax[0, 0].axhline(V_cmd, color="gray", ls="--", lw=0.8)
    ax[0, 1].axhline(h_cmd, color="gray", ls="--", lw=0.8)
    _tracking_error_panels(err, responses, {"V": V_cmd, "h": h_cmd})
    for j, name in ((0, "phi"), (1, "delta_e")):
        lim = ACTUATOR_LIMITS[name]
        scale = 1.0 if name == "phi" else _DEG
        for v in (lim["lower"], lim["upper"]):
            ax[2, j].axhline(v * scale, color="gray", ls="-.", lw=0.8)
    panels = [
        (ax[0, 0], "(a) velocity", "V [ft/s]"),
        (ax[0, 1], "(b) altitude", "h [ft]"),
        (err[0], "(c) velocity error against V_ref", "V − V_ref [ft/s]"),
        (err[1], "(d) altitude error against h_ref", "h − h_ref [ft]"),
        (ax[1, 0], "(e) flight-path angle", "γ [deg]"),
        (ax[1, 1], "(f) angle of attack", "α [deg]"),
        (ax[1, 2], "(g) pitch rate", "Q [deg/s]"),
        (ax[2, 0], "(h) fuel equivalence ratio", "φ [-]"),
        (ax[2, 1], "(i) elevator", "δe [deg]"),
        (ax[2, 2], "(j) flexible modes (ILLUSTRATIVE data)", "η [-]"),
        (ax[3, 0], "(k) adaptive terms, velocity loop θ_V",
         "(θ̂ + β − θ0)/|θ0| [-]"),
        (ax[3, 1], "(l) adaptive terms, flight-path loop θ_γ", ""),
        (ax[3, 2], "(m) adaptive terms, pitch loop θ_Q", "")]
    for a, head, ylabel in panels:
        a.set_title(head, fontsize=10, loc="left")
        a.set_ylabel(ylabel)
        a.grid(True, alpha=0.3)
    for a in ax[3]:
        a.set_xlabel("time [s]")
        a.legend(fontsize=8, loc="best")
    ax[2, 2].legend(fontsize=8, loc="best", ncol=3)
    handles = [Line2D([], [], **{k: v for k, v in st.items()
                                 if k != "label"}, label=st["label"])
               for law, st in _LAW_STYLE.items() if law in responses]
    handles += [Line2D([], [], color="k", ls=":",
                       label="filtered reference (a, b)"),
                Line2D([], [], color="gray", ls="--",
                       label=f"command: +{settings.dV:g} ft/s, "
                             f"+{settings.dh:g} ft (a, b)"),
                Line2D([], [], color="gray", ls=":",
                       label="acceptance ±1 ft/s, ±10 ft (c, d)"),
                Line2D([], [], color="C2", lw=0.8,
                       label="command (e–g), σ-modification"),
                Line2D([], [], color="gray", ls="-.",
                       label="actuator limits (h, i)")]
    if "pure" in responses:
        handles.insert(-1, Line2D([], [], color="C3", lw=0.8, ls="--",
                                  label="command (e–g), pure I&I"))
    legend_ax.legend(handles=handles, loc="center", fontsize=9,
                     title="shaded (k–m): the range over the loop's "
                           "adaptive entries",
                     title_fontsize=8)
    if title:
        fig.suptitle(title)
    return fig


def _tracking_error_panels(axes, responses, commands):
    """Panels (c), (d) of :func:`plot_ahv_figure`: V − V_ref [ft/s] and
    h − h_ref [ft] per law, the acceptance bands ±1 ft/s and ±10 ft
    dotted, the error at the end against `commands` ({'V', 'h'}) in the
    legend."""
    for a, (sig, unit, band) in zip(axes, (("V", "ft/s", 1.0),
                                           ("h", "ft", 10.0))):
        for law, resp in responses.items():
            st = _LAW_STYLE[law]
            y = resp.outputs
            a.plot(resp.time, y[sig] - y[f"{sig}_ref"],
                   **{k: v for k, v in st.items() if k != "label"},
                   label=f"{st['label']}: end {sig} − {sig}_cmd "
                         f"{y[sig][-1] - commands[sig]:+.3g} {unit}")
        for v in (-band, band):
            a.axhline(v, color="gray", ls=":", lw=0.8)
        a.legend(fontsize=8, loc="best")


def _balanced_disk(alpha):
    """Centre and radius of the region of the L-plane a balanced disk
    margin α excludes: the disk through −1/g and −g, g = (1+α/2)/(1−α/2)."""
    half = alpha / 2
    g = (1 + half) / (1 - half) if half < 1 else np.inf
    if not np.isfinite(g):
        return None
    return -(g + 1 / g) / 2, (g - 1 / g) / 2


def plot_loop_margins(L, margins, title="", omega=None, note="", fig=None):
    """Bode and Nyquist plots of a loop transfer with its margins marked.

    SISO: magnitude [dB] and phase [deg] with the gain crossovers (phase
    margins) and phase crossovers (gain margins) marked, and the Nyquist
    curve near −1 with the unit circle and the region the disk margin
    excludes. MIMO: μ(½(S − T)) and σ̄(½(S − T)) [-] against frequency
    with the level 1/α that sets the (multiloop) disk margin α.

    Parameters
    ----------
    L : StateSpace
        Loop transfer (negative-feedback convention, closed loop
        L/(1 + L)).
    margins : dict
        From :func:`~iictrl.margins.loop_margins`.
    title : str, optional
    omega : array_like, optional
        Frequency grid [rad/s] (default 1e-3..1e3).
    note : str, optional
        Extra line under the title (e.g. "ILLUSTRATIVE flexible data").
    fig : matplotlib.figure.Figure, optional
        Figure to draw into (cleared); default a new pyplot figure.

    Returns
    -------
    matplotlib.figure.Figure
    """

    w = np.logspace(-3, 3, 3000) if omega is None else np.asarray(omega)
    stab = ("stable" if margins["closed_loop_stable"] else
            f"UNSTABLE (pole at {margins['closed_loop_max_real_pole']:+.3g}"
            " 1/s)")
    head = f"{title}\nclosed loop {stab}; open-loop unstable poles: " \
           f"{margins['open_loop_unstable_poles']}" + (
               f"\n{note}" if note else "")
    if L.ninputs > 1:
        fig = _new_figure(fig, (7, 4.5))
        ax = fig.subplots()
        from .margins import _balanced_matrix, _size
        wf, M = _balanced_matrix(L, w)      # one response for both curves
        ax.loglog(wf, _size(M, "diagonal"),
                  label="μ(½(S − T)), independent loops")
        ax.loglog(wf, _size(M, "full"), color="0.6", lw=1,
                  label="σ̄(½(S − T)), coupled perturbation")
        a = margins["disk_margin"]
        ax.axhline(1 / a, color="C3", ls="--",
                   label=f"1/α, disk margin α = {a:.3g} "
                         f"(±{margins['disk_gain_margin_dB']:.2g} dB, "
                         f"±{margins['disk_phase_margin']:.2g}°)")
        ax.set(xlabel="ω [rad/s]", ylabel="[-]", title=head)
        ax.legend(fontsize=8)
        ax.grid(True, which="both", alpha=0.3)
        return fig
    Lw = np.asarray(L(1j * w)).reshape(-1)
    fig = _new_figure(fig, (12, 5.5))
    gs = fig.add_gridspec(2, 2, width_ratios=[1.3, 1])
    ax_m = fig.add_subplot(gs[0, 0])
    ax_p = fig.add_subplot(gs[1, 0], sharex=ax_m)
    ax_n = fig.add_subplot(gs[:, 1])
    mag_db = 20 * np.log10(np.abs(Lw))
    phase = np.degrees(np.unwrap(np.angle(Lw)))
    ax_m.semilogx(w, mag_db)
    ax_m.axhline(0.0, color="k", lw=0.6)
    ax_p.semilogx(w, phase)
    for k in range(-3, 3):
        ref = -180 + 360 * k
        if phase.min() - 30 < ref < phase.max() + 30:
            ax_p.axhline(ref, color="k", lw=0.6)
    inside = [wc for wc in margins.get("gain_crossovers", [])
              if w[0] <= wc <= w[-1]]
    for wc in inside:
        ax_m.axvline(wc, color="C2", ls=":", lw=1)
        ax_p.axvline(wc, color="C2", ls=":", lw=1)
        ph = np.degrees(np.angle(complex(np.squeeze(L(1j * wc)))))
        pm_k = (ph + 180.0 + 180.0) % 360.0 - 180.0
        ax_p.annotate(f"PM {pm_k:.3g}° @ {wc:.3g}", (wc, np.interp(
            wc, w, phase)), fontsize=7, color="C2")
    for wc in [wc for wc in margins.get("phase_crossovers", [])
               if w[0] <= wc <= w[-1]]:
        ax_m.axvline(wc, color="C3", ls="--", lw=1)
        g = abs(complex(np.squeeze(L(1j * wc))))
        if np.isclose(-20 * np.log10(g), margins["gain_margin_dB"],
                      atol=1e-6):      # label the binding one only
            ax_m.annotate(f"GM {-20 * np.log10(g):.3g} dB @ {wc:.3g}",
                          (wc, 20 * np.log10(g)), fontsize=7, color="C3")
    ax_m.set(ylabel="|L| [dB]", title=head, xlim=(w[0], w[-1]))
    dm = margins.get("delay_margin")
    ax_p.set(xlabel="ω [rad/s]", ylabel="∠L [deg]",
             title=f"delay margin {dm:.3g} s" if dm is not None else "")
    ax_m.grid(True, which="both", alpha=0.3)
    ax_p.grid(True, which="both", alpha=0.3)
    # Nyquist near −1
    ax_n.plot(Lw.real, Lw.imag, "C0", label="L(jω), ω > 0")
    ax_n.plot(Lw.real, -Lw.imag, "C0", ls="--", lw=0.8, label="ω < 0")
    th = np.linspace(0, 2 * np.pi, 400)
    ax_n.plot(np.cos(th), np.sin(th), color="0.6", lw=0.8,
              label="unit circle")
    disk = _balanced_disk(margins["disk_margin"])
    if disk is not None:
        c, r = disk
        ax_n.fill(c + r * np.cos(th), r * np.sin(th), color="C3", alpha=0.2,
                  label=f"excluded by disk margin α = "
                        f"{margins['disk_margin']:.3g}")
    ax_n.plot([-1], [0], "r+", ms=12, mew=2)
    ax_n.set(xlim=(-3, 1), ylim=(-2, 2), aspect="equal", xlabel="Re L",
             ylabel="Im L", title="Nyquist, near −1")
    ax_n.legend(fontsize=7, loc="lower right")
    ax_n.grid(True, alpha=0.3)
    return fig


_SWEEP_COLUMNS = (("phase_margin", "PM [deg]"),
                  ("delay_margin", "delay margin [s]"),
                  ("disk_margin", "disk margin α [-]"))


def plot_margin_sweep(rows, loop, title="", fig=None):
    """Margins against the σ and r factors of a sweep.

    Parameters
    ----------
    rows : list of dict
        From :func:`~iictrl.studies.ahv.ahv_margin_sweep` or
        :func:`~iictrl.studies.mds.mds_margin_sweep` (one factor at a
        time around (1, 1)).
    loop : str
        The break to plot ('delta_e', 'phi', 'mimo', 'u'). MIMO rows have
        only the disk margin.
    title : str, optional
    fig : matplotlib.figure.Figure, optional
        Figure to draw into (cleared); default a new pyplot figure.

    Returns
    -------
    matplotlib.figure.Figure
        Two columns (σ factor at r factor 1, r factor at σ factor 1), one
        row per margin, a line per freezing; unstable frozen loops are
        drawn as open markers at 0, unsettled points as crosses.
    """

    sel = [r for r in rows if r.get("loop") == loop]
    freezes = sorted({r["freeze"] for r in sel})
    fig = _new_figure(fig, (11, 8))
    axes = fig.subplots(len(_SWEEP_COLUMNS), 2, sharex="col", squeeze=False)
    for col, (key, other) in enumerate((("sigma_scale", "r_scale"),
                                        ("r_scale", "sigma_scale"))):
        for j, fz in enumerate(freezes):
            pts = sorted((r for r in sel if r["freeze"] == fz
                          and r[other] == 1.0), key=lambda r: r[key])
            for i, (m, lab) in enumerate(_SWEEP_COLUMNS):
                ax = axes[i, col]
                x = np.array([r[key] for r in pts], float)
                y = np.array([r.get(m, np.nan) for r in pts], float)
                ok = np.array([r["closed_loop_stable"] for r in pts], bool)
                settled = np.array([r.get("status", "ok") == "ok"
                                    for r in pts], bool)
                y = np.where(ok, y, 0.0)
                ax.plot(x, y, "-", color=f"C{j}", label=fz)
                ax.plot(x[ok & settled], y[ok & settled], "o",
                        color=f"C{j}")
                ax.plot(x[~ok], y[~ok], "o", mfc="none", color=f"C{j}")
                ax.plot(x[~settled], y[~settled], "x", color=f"C{j}")
                ax.set_ylabel(lab)
                ax.grid(True, alpha=0.3)
        axes[-1, col].set_xlabel({"sigma_scale": "σ factor (r factor 1)",
                                  "r_scale": "r factor (σ factor 1)"}[key])
        axes[-1, col].set_xscale("symlog", linthresh=0.1)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"{title}\nloop broken at {loop}; open marker: frozen "
                 "closed loop unstable (drawn at 0); x: not settled")
    return fig


def plot_disturbance_estimates(result, fig=None):
    """Estimates of every law along the long bounded-disturbance MDS run.

    Parameters
    ----------
    result : dict
        From :func:`~iictrl.studies.compare.compare_mds_disturbance`.
    fig : matplotlib.figure.Figure, optional
        Figure to draw into (cleared); default a new pyplot figure.

    Returns
    -------
    matplotlib.figure.Figure
        One panel per estimate (k_p/m [1/s²], k_v/m [1/s], d/m [m/s²],
        1/m [1/kg]), a line per law, the true value dashed.
    """
    from .studies.mds import ESTIMATES, MDSSettings

    truth = MDSSettings().true_parameters()
    units = {"kp_m": "1/s²", "kv_m": "1/s", "d_m": "m/s²", "inv_m": "1/kg"}
    fig = _new_figure(fig, (10, 9))
    axes = fig.subplots(len(ESTIMATES), 1, sharex=True)
    for j, (name, m) in enumerate(result["laws"].items()):
        if m["status"] != "ok":
            continue
        style = dict(color=f"C{j % 10}", lw=1.0,
                     ls="--" if "pure" in name else "-")
        for ax, p in zip(axes, ESTIMATES):
            ax.plot(m["time"], m["estimates"][p], label=name, **style)
    for ax, p in zip(axes, ESTIMATES):
        ax.axhline(truth[p], color="k", ls=":", lw=1, label="true")
        ax.set_ylabel(f"{p[4:]} [{units.get(p[4:], '')}]")
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=7, ncol=5)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(f"MDS, Δ = {result['offset']:g} + {result['amplitude']:g}"
                 f" sin({result['omega']:g} t) N, constant reference: the "
                 f"estimate θ̂ + β of each law")
    return fig


def plot_law_montecarlo(result, fig=None):
    """Success rates and error percentiles of the AHV Monte Carlo per law.

    Parameters
    ----------
    result : dict
        From :func:`~iictrl.studies.compare.compare_ahv`.
    fig : matplotlib.figure.Figure, optional
        Figure to draw into (cleared); default a new pyplot figure.

    Returns
    -------
    matplotlib.figure.Figure
        (a) share of ok and tracking cases, (b) last-30-s |V − V_ref|
        [ft/s], (c) last-30-s |h − h_ref| [ft]: p50 bars, p95 whiskers.
    """

    laws = list(result["laws"])
    x = np.arange(len(laws))
    fig = _new_figure(fig, (14, 4.8))
    ax = fig.subplots(1, 3)
    ok = [result["laws"][k]["success_rate"] for k in laws]
    tr = [result["laws"][k]["tracking_rate"] for k in laws]
    ax[0].bar(x - 0.2, ok, 0.4, label="loop kept (ok)")
    ax[0].bar(x + 0.2, tr, 0.4, label="and within the Fig. 5 bounds")
    ax[0].set(ylim=(0, 1), title="(a) share of cases")
    ax[0].legend(fontsize=8)
    for a, (m, lab) in zip(ax[1:], (("V_err_max_last", "(b) |V − V_ref|, "
                                     "last 30 s [ft/s]"),
                                    ("h_err_max_last", "(c) |h − h_ref|, "
                                     "last 30 s [ft]"))):
        p50 = np.array([result["laws"][k]["percentiles"].get(m, {}).get(
            "p50", np.nan) for k in laws])
        p95 = np.array([result["laws"][k]["percentiles"].get(m, {}).get(
            "p95", np.nan) for k in laws])
        a.bar(x, p50, 0.6, color="C2", label="median")
        a.errorbar(x, p50, yerr=[np.zeros_like(p50), p95 - p50], fmt="none",
                   ecolor="k", capsize=3, label="to p95")
        a.set(title=lab, yscale="log")
        a.legend(fontsize=8)
    for a in ax:
        a.set_xticks(x)
        a.set_xticklabels(laws, rotation=45, ha="right", fontsize=8)
        a.grid(True, axis="y", alpha=0.3)
    fig.suptitle(f"AHV, {result['scenario']}, {result['n']} ΔC draws (±40 "
                 f"%) per law, the same draws and noise for every law; "
                 f"flexible data ILLUSTRATIVE")
    return fig


def plot_worst_case(result, title="", fig=None):
    """The progress of a worst-case search.

    Parameters
    ----------
    result : dict
        From :func:`~iictrl.worstcase.worst_case`.
    title : str, optional
        What was searched (e.g. the scenario and the design), before the
        title's summary.
    fig : matplotlib.figure.Figure, optional
        Figure to draw into (cleared); default a new pyplot figure.

    Returns
    -------
    matplotlib.figure.Figure
        The objective of every evaluation (by phase: vertices, extremes,
        the optimizer; lost cases at the bottom, marked) and the running
        worst, against the evaluation number; the zero line is the bound.
    """
    fig = _new_figure(fig, (8, 4.5))
    ax = fig.subplots()
    h = np.asarray(result["history"], float)
    k = np.arange(1, len(h) + 1)
    ph = result["phases"]
    cuts = np.cumsum([ph["vertices"], ph["extremes"], ph["optimizer"]])
    lost = np.array([st not in ("ok", "infeasible")
                     for st in result["status"]], bool)
    infeasible = np.array([st == "infeasible" for st in result["status"]],
                          bool)
    for (a, b), (label, c) in zip(
            [(0, cuts[0]), (cuts[0], cuts[1]), (cuts[1], cuts[2])],
            [("vertices", "C0"), ("extremes", "C1"), ("optimizer", "C2")]):
        sel = np.zeros(len(h), bool)
        sel[int(a):int(b)] = True
        sel &= ~infeasible
        ax.plot(k[sel], h[sel], ".", color=c, label=label, ms=4)
    if infeasible.any():
        ax.plot(k[infeasible], h[infeasible], "|", color="0.6", ms=5,
                label="infeasible (never the worst)")
    if lost.any():
        ax.plot(k[lost], h[lost], "x", color="C3", label="lost")
    ax.step(k, np.minimum.accumulate(h) if len(h) else h, where="post",
            color="k", lw=1.2, label="worst so far")
    ax.axhline(0.0, color="C3", lw=0.8, ls="--", label="bound")
    if lost.any():             # lost cases sit far below the others
        ax.set_yscale("symlog", linthresh=1e-3)
    ax.set_xlabel("evaluation")
    ax.set_ylabel("robustness margin (< 0: violated)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    w = result["worst"][0] if result["worst"] else None
    where = ""
    if w is not None:
        where = (f" at {w['draw']}" if len(w["draw"]) <= 4 else
                 f" (evaluation {w['case'] + 1} of {len(h)}, "
                 f"{len(w['draw'])} parameters)")
    fig.suptitle((f"{title}: " if title else "") + "worst-case search" + (
        f": worst {w['objective']:.3g}{where}, {result['lost']} lost"
        if w else ""), fontsize=9)
    return fig


def plot_margins_along(result, title="", fig=None):
    """Frozen-loop margins against time along a run.

    Parameters
    ----------
    result : dict
        From :func:`~iictrl.margins.margins_along`.
    title : str, optional
    fig : matplotlib.figure.Figure, optional
        Figure to draw into (cleared); default a new pyplot figure.

    Returns
    -------
    matplotlib.figure.Figure
        Four panels against t [s]: the lower and upper gain margins [dB],
        the phase margin [deg], the delay margin [s] and the disk margin
        α [-]; a line per loop, the worst of each marked; skipped
        instants (no loop there: a limit active) as grey ticks.
    """
    fig = _new_figure(fig, (9, 8))
    axes = fig.subplots(4, 1, sharex=True)
    panels = [(("gain_margin_lower_dB", "gain_margin_upper_dB"),
               "GM [dB]"), (("phase_margin",), "PM [deg]"),
              (("delay_margin",), "DM [s]"), (("disk_margin",), "disk α")]
    for j, (name, rows) in enumerate(result["loops"].items()):
        c = f"C{j % 10}"
        t = np.asarray(rows["t"], float)
        for ax, (keys, label) in zip(axes, panels):
            for k, key in enumerate(keys):
                v = np.asarray(rows[key], float)
                ax.plot(t, v, color=c, ls="-" if k == 0 else "--",
                        label=f"{name}" if k == 0 else None, lw=1.0)
                w = result["worst"][name].get(key)
                if w is not None:
                    ax.plot([w["t"]], [w["value"]], "o", color=c, ms=4)
            ax.set_ylabel(label)
            ax.grid(True, alpha=0.3)
    for s in result["skipped"]:
        for ax in axes:
            ax.axvline(s["t"], color="0.8", lw=0.5)
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle((title + ": " if title else "") + "frozen-loop margins "
                 "along the run (dots: the worst)", fontsize=9)
    return fig
