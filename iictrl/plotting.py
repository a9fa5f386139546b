"""Figures of the paper's studies (matplotlib, no display needed)."""

import numpy as np

__all__ = ["plot_mds_figure", "plot_ahv_figure"]

_LAW_STYLE = {"sigma": dict(color="C0", label="I&I with σ-modification"),
              "pure": dict(color="C1", label="pure I&I", linestyle="--")}


def plot_mds_figure(responses, settings, title=""):
    """Four panels of Fig. 2/3: states, actuator, θ_1 and θ_2 estimates.

    Parameters
    ----------
    responses : dict
        ``{law: TimeResponseData}`` for 'sigma' and/or 'pure'.
    settings : MDSSettings
        Gives the limits and the true parameters drawn for reference.
    title : str, optional
        Figure title.

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(12, 8), sharex=True)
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
    fig.tight_layout()
    return fig


def plot_ahv_figure(responses, settings, title=""):
    """The four panels of Figs. 5/6 of the paper, both laws overlaid.

    (a) velocity and altitude with references; (b) γ, α, Q with their
    commands; (c) actuators with their limits and the flexible modes
    (ILLUSTRATIVE data); (d) the adaptive terms, as relative deviations
    (θ̂ + β − θ0)/|θ0| of the estimates from their nominal values, per loop.

    Parameters
    ----------
    responses : dict
        ``{law: TimeResponseData}``.
    settings : AHVSettings
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from .plants import ahv_regressors as R
    from .plants.ahv import ACTUATOR_LIMITS, calibrate_flexible

    nominal = R.true_theta(calibrate_flexible())
    fig, ax = plt.subplots(4, 3, figsize=(15, 13))
    ax[0, 2].axis("off")
    for law, resp in responses.items():
        st = _LAW_STYLE[law]
        kw = {k: v for k, v in st.items() if k != "label"}
        lab = st["label"]
        t, y = resp.time, resp.outputs
        ax[0, 0].plot(t, y["V"], label=f"V ({lab})", **kw)
        ax[0, 1].plot(t, y["h"], label=f"h ({lab})", **kw)
        for j, (sig, unit, scale) in enumerate(
                (("gamma", "deg", 180 / np.pi), ("alpha", "deg", 180 / np.pi),
                 ("Q", "deg/s", 180 / np.pi))):
            ax[1, j].plot(t, y[sig] * scale, label=f"{sig} ({law})", **kw)
            cmd = "gamma_c" if sig == "gamma" else f"{sig}_c"
            ax[1, j].plot(t, y[cmd] * scale, lw=0.8, alpha=0.7,
                          label=f"{cmd} ({law})",
                          **{**kw, "color": "C2" if law == "sigma" else "C3"})
            ax[1, j].set(ylabel=f"{sig} [{unit}]")
        ax[2, 0].plot(t, y["phi"], label=f"φ ({law})", **kw)
        ax[2, 1].plot(t, np.degrees(y["delta_e"]), label=f"δe ({law})", **kw)
        for k in range(3):
            ax[2, 2].plot(t, y[f"eta{k + 1}"], lw=0.8,
                          label=f"η{k + 1} ({law})",
                          **{**kw, "color": f"C{k + 4}"})
        for j, prefix in enumerate(("est_v_", "est_g_", "est_q_")):
            for n in resp.output_labels:
                if n.startswith(prefix):
                    ax[3, j].plot(t, (y[n] - nominal[n[4:]])
                                  / abs(nominal[n[4:]]), lw=0.7,
                                  **{k: v for k, v in kw.items()
                                     if k != "color"},
                                  color="C0" if law == "sigma" else "C1")
    t0 = next(iter(responses.values()))
    ax[0, 0].plot(t0.time, t0.outputs["V_ref"], "k:", label="V_ref")
    ax[0, 1].plot(t0.time, t0.outputs["h_ref"], "k:", label="h_ref")
    for j, name in ((0, "phi"), (1, "delta_e")):
        lim = ACTUATOR_LIMITS[name]
        scale = 1.0 if name == "phi" else 180 / np.pi
        for v in (lim["lower"], lim["upper"]):
            ax[2, j].axhline(v * scale, color="gray", ls="-.", lw=0.8)
    ax[0, 0].set(title="(a) velocity and reference", ylabel="V [ft/s]")
    ax[0, 1].set(title="(a) altitude and reference", ylabel="h [ft]")
    ax[1, 0].set_title("(b) flight-path angle and command")
    ax[1, 1].set_title("(b) angle of attack and command")
    ax[1, 2].set_title("(b) pitch rate and command")
    ax[2, 0].set(title="(c) fuel equivalence ratio (limits dash-dot)",
                 ylabel="φ [-]")
    ax[2, 1].set(title="(c) elevator (limits dash-dot)", ylabel="δe [deg]")
    ax[2, 2].set(title="(c) flexible modes (ILLUSTRATIVE data)",
                 ylabel="η [-]")
    for j, loop in enumerate(("velocity θ_v", "flight-path θ_γ",
                              "pitch θ_q")):
        ax[3, j].set(title=f"(d) adaptive terms, {loop}",
                     ylabel="(θ̂+β−θ0)/|θ0|", xlabel="time [s]")
    for a in ax.flat:
        if a.axison:
            a.grid(True, alpha=0.3)
    for a in list(ax[0, :2]) + list(ax[1]) + list(ax[2]):
        a.legend(fontsize=7, loc="best")
    handles = [plt.Line2D([], [], **{k: v for k, v in st.items()
                                     if k != "label"}, label=st["label"])
               for law, st in _LAW_STYLE.items() if law in responses]
    ax[0, 2].legend(handles=handles, loc="center", fontsize=11)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig
